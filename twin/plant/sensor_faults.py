"""Sensor faults as data: the ``[[sensor_fault]]`` tables of a scenario (pure: parses, no I/O).

Value faults (applied by ``hydrotwin.twin.plant.sensors.SensorModel``) name a sensor as at the edge::

    [[sensor_fault]]
    kind = "spikes"          # dropout | stuck | spikes | bias_drift
    sensor = "p_pump"        # p_pump p_cyl p_tank x q_pump valve t_oil n_shaft tq_shaft
    start_s = 45
    duration_s = 5
    magnitude_bar = 50       # spikes: spike size; bias_drift: bias reached at the end
    rate_hz = 20             # spikes only: mean spike rate

    [[sensor_fault]]
    kind = "gain_drift"      # the sensor's gain moves by magnitude_pct over ramp_s, then stays
    sensor = "q_pump"
    start_s = 120
    duration_s = 1e6
    magnitude_pct = -8       # a relative change: only _pct / _frac units
    ramp_s = 0               # optional: 0 is a step

Frame faults (applied where frames are encoded) name a message::

    [[sensor_fault]]
    kind = "lost_frames"     # lost_frames | wrong_length
    message = "motion"       # pressure | motion | drive
    start_s = 92
    duration_s = 5
    fraction = 0.1           # exactly one of: fraction of frames (0..1], rate_hz (random
                             # frames per second), count (that many frames, evenly spread)

Magnitudes carry a unit of the sensor's dimension (``magnitude_bar``, ``magnitude_mm``,
``magnitude_lpm``, ``magnitude_pct``, ``magnitude_c``, ``magnitude_rpm``, ``magnitude_nm``); a
magnitude is a difference, so only the unit's factor applies (``magnitude_k`` = ``magnitude_c``).
Errors are one line naming the scenario file and the key (``hydrotwin.twin.params.ConfigError``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from hydrotwin.twin.params import ConfigError, check_number
from hydrotwin.twin.plant.sensors import FRAME_FAULT_KINDS, VALUE_FAULT_KINDS, SensorFault
from hydrotwin.twin.units import UNITS, split_unit

# edge sensor name -> (hydrotwin.twin.sample.SENSORS name, dimension of its magnitude)
EDGE_SENSORS: dict[str, tuple[str, str]] = {
    "p_pump": ("p_pump_pa", "pressure"), "p_cyl": ("p_cyl_pa", "pressure"),
    "p_tank": ("p_tank_pa", "pressure"), "x": ("x_m", "length"),
    "q_pump": ("q_pump_m3_per_s", "flow"), "valve": ("valve_cmd", "fraction"),
    "t_oil": ("t_oil_c", "temperature"), "n_shaft": ("n_shaft_rad_per_s", "angular_speed"),
    "tq_shaft": ("tq_shaft_nm", "torque"),
}
MESSAGES = ("pressure", "motion", "drive")
_TORQUE_UNITS = {"nm": 1.0, "n_m": 1.0, "knm": 1e3}
_EXAMPLE_UNIT = {"pressure": "bar", "length": "mm", "flow": "lpm", "fraction": "pct",
                 "temperature": "c", "angular_speed": "rpm", "torque": "nm"}
_COMMON = ("kind", "start_s", "duration_s")
_KEYS = {
    "dropout": _COMMON + ("sensor",),
    "stuck": _COMMON + ("sensor",),
    "spikes": _COMMON + ("sensor", "magnitude", "rate_hz"),
    "bias_drift": _COMMON + ("sensor", "magnitude"),
    "gain_drift": _COMMON + ("sensor", "magnitude", "ramp_s"),
    "lost_frames": _COMMON + ("message", "fraction", "rate_hz", "count"),
    "wrong_length": _COMMON + ("message", "fraction", "rate_hz", "count"),
}


@dataclass(frozen=True)
class FrameFault:
    """Frames of ``message`` lost or sent with a wrong length from ``start_s`` for
    ``duration_s``: a ``fraction`` of them, or random ones at ``rate_hz``, or ``count`` of them
    evenly spread over the window (exactly one of the three is non-zero)."""

    kind: str
    message: str
    start_s: float
    duration_s: float
    fraction: float = 0.0
    rate_hz: float = 0.0
    count: int = 0

    @property
    def end_s(self) -> float:
        return self.start_s + self.duration_s


def _fail(where: str, msg: str) -> ConfigError:
    return ConfigError(f"{where}: {msg}")


def _number(raw: Any, where: str, qual: str) -> float:
    return check_number(raw, qual, where, sign="signed")  # signs are checked per kind


def _magnitude_factor(unit: str | None, dim: str) -> float | None:
    if unit is None:
        return None
    if dim == "torque":
        return _TORQUE_UNITS.get(unit)
    u = UNITS.get(unit)
    return u[1] if u is not None and u[0] == dim else None


def parse_sensor_faults(tables: Any, where: str = "<scenario>"
                        ) -> tuple[tuple[SensorFault, ...], tuple[FrameFault, ...]]:
    """(value faults, frame faults) from the list of ``[[sensor_fault]]`` tables."""
    if tables is None:
        return (), ()
    if not isinstance(tables, list):
        raise _fail(where, "sensor_fault: expected an array of tables [[sensor_fault]]")
    values: list[SensorFault] = []
    frames: list[FrameFault] = []
    for i, t in enumerate(tables):
        f = _one(t, i, where)
        (values if isinstance(f, SensorFault) else frames).append(f)
    return tuple(values), tuple(frames)


def faults_of(scenario) -> tuple[tuple[SensorFault, ...], tuple[FrameFault, ...]]:
    """The sensor and frame faults of a ``hydrotwin.twin.plant.scenario.Scenario`` (from ``extra``)."""
    return parse_sensor_faults(scenario.extra.get("sensor_fault"), scenario.where)


def _one(t: Any, i: int, where: str) -> SensorFault | FrameFault:
    ctx = f"sensor_fault[{i}]."
    if not isinstance(t, dict):
        raise _fail(where, f"sensor_fault[{i}]: expected a table")
    kind = t.get("kind")
    kinds = VALUE_FAULT_KINDS + FRAME_FAULT_KINDS
    if kind not in kinds:
        raise _fail(where, f"{ctx}kind: must be one of {', '.join(kinds)}, got {kind!r}")
    allowed = _KEYS[kind]
    mag_key = None
    for key in t:
        if key in allowed and key != "magnitude":
            continue
        if "magnitude" in allowed and (key == "magnitude" or key.startswith("magnitude_")):
            if mag_key is not None:
                raise _fail(where, f"{ctx}{key}: magnitude given twice ({mag_key})")
            mag_key = key
            continue
        base, unit = split_unit(key)
        if base in ("start", "duration") and unit is not None:
            raise _fail(where, f"{ctx}{key}: give times in seconds ({base}_s)")
        raise _fail(where, f"{ctx}{key}: unknown key for a {kind} fault "
                    f"(known: {', '.join(_known(kind))})")
    for req in ("start_s", "duration_s"):
        if req not in t:
            raise _fail(where, f"{ctx}{req}: missing")
    start = _number(t["start_s"], where, ctx + "start_s")
    dur = _number(t["duration_s"], where, ctx + "duration_s")
    if start < 0:
        raise _fail(where, f"{ctx}start_s: must not be negative, got {start:g}")
    if dur <= 0:
        raise _fail(where, f"{ctx}duration_s: must be positive, got {dur:g}")

    if kind in FRAME_FAULT_KINDS:
        msg = t.get("message")
        if msg is None:
            raise _fail(where, f"{ctx}message: missing (one of {', '.join(MESSAGES)})")
        if msg not in MESSAGES:
            raise _fail(where, f"{ctx}message: must be one of {', '.join(MESSAGES)}, got {msg!r}")
        given = [k for k in ("fraction", "rate_hz", "count") if k in t]
        if len(given) != 1:
            raise _fail(where, f"{ctx}{given[1] if given else 'fraction'}: give exactly one of "
                        "fraction, rate_hz, count")
        k = given[0]
        if k == "count":
            c = t["count"]
            if isinstance(c, bool) or not isinstance(c, int) or c < 1:
                raise _fail(where, f"{ctx}count: expected a whole number >= 1, got {c!r}")
            return FrameFault(kind, msg, start, dur, count=c)
        v = _number(t[k], where, ctx + k)
        if k == "fraction" and not 0.0 < v <= 1.0:
            raise _fail(where, f"{ctx}fraction: must be in (0, 1], got {v:g}")
        if k == "rate_hz" and not v > 0:
            raise _fail(where, f"{ctx}rate_hz: must be positive, got {v:g}")
        return FrameFault(kind, msg, start, dur, **{k: v})

    sensor = t.get("sensor")
    if sensor is None:
        raise _fail(where, f"{ctx}sensor: missing (one of {', '.join(EDGE_SENSORS)})")
    if sensor not in EDGE_SENSORS:
        raise _fail(where, f"{ctx}sensor: must be one of {', '.join(EDGE_SENSORS)}, got {sensor!r}")
    name, dim = EDGE_SENSORS[sensor]
    if kind == "gain_drift":
        dim = "fraction"  # a relative change of the gain, whatever the sensor measures
    magnitude = 0.0
    if "magnitude" in allowed:
        if mag_key is None:
            raise _fail(where, f"{ctx}magnitude_{_EXAMPLE_UNIT[dim]}: missing (the "
                        f"{'spike size' if kind == 'spikes' else 'bias reached at the end'})")
        unit = mag_key[len("magnitude_"):].lower() if mag_key != "magnitude" else None
        factor = _magnitude_factor(unit, dim)
        if factor is None:
            raise _fail(where, f"{ctx}{mag_key}: {sensor} takes a {dim} "
                        f"(write e.g. magnitude_{_EXAMPLE_UNIT[dim]})")
        magnitude = _number(t[mag_key], where, ctx + mag_key) * factor
    rate = 0.0
    if kind == "spikes":
        if "rate_hz" not in t:
            raise _fail(where, f"{ctx}rate_hz: missing (mean spikes per second)")
        rate = _number(t["rate_hz"], where, ctx + "rate_hz")
        if not rate > 0:
            raise _fail(where, f"{ctx}rate_hz: must be positive, got {rate:g}")
        if magnitude <= 0:
            raise _fail(where, f"{ctx}{mag_key}: a spike size must be positive")
    ramp = 0.0
    if kind == "gain_drift" and "ramp_s" in t:
        ramp = _number(t["ramp_s"], where, ctx + "ramp_s")
        if ramp < 0:
            raise _fail(where, f"{ctx}ramp_s: must not be negative, got {ramp:g}")
    return SensorFault(kind, name, start, dur, magnitude, rate, ramp)


def _known(kind: str) -> list[str]:
    return [k if k != "magnitude" else "magnitude_<unit>" for k in _KEYS[kind]]


__all__ = ["FrameFault", "EDGE_SENSORS", "MESSAGES", "parse_sensor_faults", "faults_of"]
