"""The efficiency-envelope monitor: estimates against the map and the zones, as events.

Expected efficiency comes from the map of Eqs. (7)-(9) at the measured pump pressure and oil
temperature (the paper's map, or one calibrated on a healthy machine). A departure is raised
when the estimated eta_o stays more than ``eff_tol`` below it for ``eff_debounce_s`` of loaded
operation inside the map's validity range, and cleared with hysteresis. Zones: oil temperature
and pump pressure warnings and alarms; leakage referred to 40 C against its healthy baseline.

The flow meter is checked against what separates its gain from the pump's leakage (the piston
while lifting with the relief shut, or readings at low pump pressure; ``Estimate.flow_separation``):
its gain moving more than ``meter_tol`` from the baseline's is a ``sensor_fault`` of ``q_pump``
(a drifting meter, not pump wear), which does not suspend the efficiency verdict (eta_v is then
measured without the meter). On a circuit where nothing separates them an ``ambiguity`` event
(severity ``info``, not an alarm, no flag bit) says so once the baseline is learned, and every
efficiency message names the meter as the other possible cause. An estimate whose eta_o sigma
exceeds ``eff_tol`` (or is unknown) gives no efficiency verdict.

Departure from the paper: the envelope is the map itself with tolerance bands, not the paper's
prose (its "peak at the design point" and "below 75 % beyond 210 bar" do not follow from its
equations, NOTES.md). The paper's map is only trusted between 30 and 70 C: it is fitted at
40 C and, read linearly, gives eta_v = 1 near 26 C, above what a real pump reaches.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from hydrotwin.twin import physics as ph
from hydrotwin.twin.blocks import Block, fault_cause
from hydrotwin.twin.estimator import Estimate
from hydrotwin.twin.params import EfficiencyMap, Fluid
from hydrotwin.twin.sample import SENSORS

KINDS = ("leakage", "efficiency", "over_temperature", "over_pressure", "sensor_fault", "stale")
# TWIN_STATE flag bit of each kind (the DBC documents the same bits)
FLAG_BITS = {kind: 1 << i for i, kind in enumerate(KINDS)}
_LEAK, _EFF, _TEMP, _PRES, _SENSOR, _STALE = (FLAG_BITS[k] for k in KINDS)
_P_PUMP, _T_OIL = SENSORS.index("p_pump_pa"), SENSORS.index("t_oil_c")
_NO_FAULT = bytes(len(SENSORS))  # a block's ``faulty`` (bool per channel) with none set


@dataclass(frozen=True)
class EnvelopeConfig:
    eff_tol: float = 0.03  # fraction: 3 %-points below the map
    eff_hysteresis: float = 0.01
    eff_debounce_s: float = 5.0  # of loaded operation
    # a run of the other verdict shorter than this (of loaded operation) pauses the debounce
    # instead of restarting it: on a short duty cycle the pressure passes through the map's
    # range on every transition, and a lift (up to ~3.5 s) runs below the relief, where a worn
    # pump's deficit is smaller (leakage grows with pressure)
    eff_gap_s: float = 4.0
    loaded_min_pa: float = 100e5
    map_p_range_pa: tuple[float, float] = (100e5, 220e5)
    map_t_range_c: tuple[float, float] = (30.0, 70.0)
    temp_warn_c: float = 55.0
    temp_alarm_c: float = 65.0
    temp_hysteresis_c: float = 2.0
    temp_debounce_s: float = 0.3
    temp_smoothing_s: float = 0.5  # oil temperature is judged on a 0.5 s average: sensor noise
                                   # must not reset the debounce while the oil warms slowly
    pressure_warn_pa: float = 200e5
    pressure_alarm_pa: float = 210e5
    pressure_hysteresis_pa: float = 5e5
    pressure_debounce_s: float = 0.2
    leak_warn_ratio: float = 5.0
    leak_alarm_ratio: float = 10.0
    leak_clear_fraction: float = 0.8
    leak_debounce_s: float = 0.5
    clear_s: float = 2.0
    sensor_clear_s: float = 1.0
    meter_tol: float = 0.03  # flow-meter gain off its baseline by this: a sensor_fault (3x a 1 % class)
    meter_clear_tol: float = 0.015
    meter_debounce_s: float = 3.0
    # sensors this machine does not have (edge names, e.g. "x", "p_cyl" on a pump rig): their
    # missing readings are not faults
    absent_sensors: tuple[str, ...] = ()


@dataclass(frozen=True)
class Event:
    t: float
    actuator: str
    kind: str
    state: str  # raised | cleared
    severity: str  # warning | alarm
    value: float
    expected: float
    message: str
    sensor: str | None = None

    def as_dict(self) -> dict:
        d = {"t": round(self.t, 6), "actuator": self.actuator, "kind": self.kind,
             "state": self.state, "severity": self.severity, "value": _num(self.value),
             "expected": _num(self.expected), "message": self.message}
        if self.sensor is not None:
            d["sensor"] = self.sensor
        return d


def _num(x: float):
    return None if x is None or not math.isfinite(x) else round(float(x), 9)


@dataclass
class Debounced:
    """A condition that must hold for ``on_s`` to raise and fail for ``off_s`` to clear."""

    on_s: float
    off_s: float
    active: bool = False
    _since: float = math.nan

    def update(self, t: float, cond: bool | None, dt: float = 0.0) -> str | None:
        """``cond`` None means no verdict now (timer paused). Returns 'raised'/'cleared'."""
        if cond is None:
            return None
        want = cond if not self.active else not cond
        if not want:
            self._since = math.nan
            return None
        if not math.isfinite(self._since):
            self._since = 0.0
        self._since += dt
        if self._since + 1e-9 >= (self.on_s if not self.active else self.off_s):
            self.active = not self.active
            self._since = math.nan
            return "raised" if self.active else "cleared"
        return None


@dataclass
class EnvelopeMonitor:
    """One actuator's monitor: feed it each block and estimate, collect events."""

    actuator: str
    emap: EfficiencyMap
    fluid: Fluid
    config: EnvelopeConfig = field(default_factory=EnvelopeConfig)

    def __post_init__(self) -> None:
        c = self.config
        self.eff = Debounced(c.eff_debounce_s, c.eff_debounce_s)
        self.temp = {"warning": Debounced(c.temp_debounce_s, c.clear_s),
                     "alarm": Debounced(c.temp_debounce_s, c.clear_s)}
        self.pres = {"warning": Debounced(c.pressure_debounce_s, c.clear_s),
                     "alarm": Debounced(c.pressure_debounce_s, c.clear_s)}
        self.leak = {"warning": Debounced(c.leak_debounce_s, c.clear_s),
                     "alarm": Debounced(c.leak_debounce_s, c.clear_s)}
        self.sensor = {name: Debounced(0.0, c.sensor_clear_s) for name in SENSORS}
        # the same objects in the order ``update`` judges them (no dict or tuple built per block)
        self._temp_checks = ((self.temp["warning"], "warning", c.temp_warn_c),
                             (self.temp["alarm"], "alarm", c.temp_alarm_c))
        self._pres_checks = ((self.pres["warning"], "warning", c.pressure_warn_pa),
                             (self.pres["alarm"], "alarm", c.pressure_alarm_pa))
        self._leak_checks = ((self.leak["warning"], "warning", c.leak_warn_ratio),
                             (self.leak["alarm"], "alarm", c.leak_alarm_ratio))
        self._sensor_checks = tuple((i, name, _label(name), self.sensor[name])
                                    for i, name in enumerate(SENSORS)
                                    if _label(name) not in c.absent_sensors)
        self.meter = Debounced(c.meter_debounce_s, c.meter_debounce_s)  # q_pump gain drift
        self.ambiguous = False
        self._eff_other = 0.0  # loaded time of the verdict that keeps the present state
        self.stale_active = False
        self._t_last = math.nan
        self._t_smooth = math.nan
        self._sensor_active = 0  # sensors with a raised fault (lets healthy blocks skip the loop)
        self.expected_eta_o = math.nan
        self.counts = {k: 0 for k in KINDS}

    @property
    def flags(self) -> int:
        (lw, _, _), (la, _, _) = self._leak_checks
        (tw, _, _), (ta, _, _) = self._temp_checks
        (pw, _, _), (pa, _, _) = self._pres_checks
        bits = 0
        if lw.active or la.active:
            bits |= _LEAK
        if self.eff.active:
            bits |= _EFF
        if tw.active or ta.active:
            bits |= _TEMP
        if pw.active or pa.active:
            bits |= _PRES
        # _sensor_active counts the sensors raised and not cleared (only ``update`` moves them)
        if self._sensor_active > 0 or self.meter.active:
            bits |= _SENSOR
        if self.stale_active:
            bits |= _STALE
        return bits

    def active(self) -> list[str]:
        return [k for k in KINDS if self.flags & FLAG_BITS[k]]

    def _event(self, t, kind, state, severity, value, expected, message, sensor=None) -> Event:
        if state == "raised":
            self.counts[kind] += 1
        return Event(t, self.actuator, kind, state, severity, value, expected, message, sensor)

    def expected(self, p_pa: float, t_c: float) -> float:
        """eta_o the map expects at this pump pressure and oil temperature (Eqs. 7-9, 6)."""
        return ph.overall_efficiency_at(p_pa, t_c, self.emap, self.fluid)

    def stale(self, t: float, is_stale: bool, what: str = "telemetry") -> list[Event]:
        """The service reports silence of an actuator's input (or its end)."""
        if is_stale == self.stale_active:
            return []
        self.stale_active = is_stale
        state = "raised" if is_stale else "cleared"
        msg = f"{what} silent" if is_stale else f"{what} resumed"
        return [self._event(t, "stale", state, "warning", math.nan, math.nan, msg)]

    def update(self, block: Block, est: Estimate | None, baseline_leak_40c: float,
               baseline_flow_gain: float = math.nan) -> list[Event]:
        c = self.config
        t = block.t_s
        dt = 0.0 if not math.isfinite(self._t_last) else max(0.0, min(t - self._t_last, 1.0))
        self._t_last = t
        out: list[Event] = []

        # sensor faults: flagged by the sender, stuck or dropped out (a lost frame is not one)
        faulty = block.faulty
        if self._sensor_active > 0 or (faulty.tobytes() != _NO_FAULT if faulty.dtype == bool
                                       else faulty.any()):
            for i, name, label, d in self._sensor_checks:
                bad = bool(faulty[i])
                before = d.active
                st = d.update(t, bad, dt)
                if st:
                    self._sensor_active += 1 if st == "raised" else -1
                    why = fault_cause(block, i)
                    msg = f"{label} {why}" if st == "raised" else f"{label} healthy again"
                    out.append(self._event(t, "sensor_fault", st, "warning",
                                           1.0 if not before else 0.0, 0.0, msg, sensor=label))

        # the two channels as Python floats (the same doubles; numpy scalar arithmetic is slower)
        mean = block.mean
        p, t_raw = float(mean[_P_PUMP]), float(mean[_T_OIL])
        isfinite = math.isfinite
        if isfinite(t_raw):
            if not isfinite(self._t_smooth):
                self._t_smooth = t_raw
            a = min(1.0, dt / c.temp_smoothing_s) if c.temp_smoothing_s > 0 else 1.0
            self._t_smooth += a * (t_raw - self._t_smooth)
        temp = self._t_smooth if isfinite(t_raw) else math.nan
        if isfinite(temp):
            for d, sev, lim in self._temp_checks:
                if not d.active and not temp > lim:
                    d._since = math.nan  # what d.update does then (nothing wanted), without the call
                    continue
                cond = temp > lim if not d.active else temp > lim - c.temp_hysteresis_c
                st = d.update(t, cond, dt)
                if st:
                    out.append(self._event(t, "over_temperature", st, sev, temp, lim,
                                           f"oil {temp:.1f} C {'above' if st == 'raised' else 'back below'} {lim:g} C"))
        if isfinite(p):
            for d, sev, lim in self._pres_checks:
                if not d.active and not p > lim:
                    d._since = math.nan  # as in the temperature check
                    continue
                cond = p > lim if not d.active else p > lim - c.pressure_hysteresis_pa
                st = d.update(t, cond, dt)
                if st:
                    out.append(self._event(t, "over_pressure", st, sev, p / 1e5, lim / 1e5,
                                           f"pump {p / 1e5:.1f} bar {'above' if st == 'raised' else 'back below'} {lim / 1e5:g} bar"))
        if est is None:
            return out

        # efficiency departure, only in loaded operation inside the map's range
        verdict: bool | None = None
        in_range = (isfinite(p) and isfinite(temp)
                    and c.map_p_range_pa[0] <= p <= c.map_p_range_pa[1]
                    and c.map_t_range_c[0] <= temp <= c.map_t_range_c[1]
                    and p > c.loaded_min_pa and isfinite(est.eta_o))
        # a drifting flow meter (self.meter) does not suspend it: eta_v is measured without it
        sensors_ok = self._sensor_active == 0
        # False for NaN: unknown is no verdict. Where the circuit cannot tell pump from meter,
        # the apparent departure is judged (the message names both causes) without the part
        # of the sigma that is which-cause
        s_eo = est.eta_o_sigma
        if est.eta_v_cause_sigma > 0:
            s_eo = math.sqrt(max(s_eo * s_eo - (est.eta_m * est.eta_v_cause_sigma) ** 2, 0.0))
        sure = s_eo <= c.eff_tol
        if in_range and sensors_ok and sure:
            exp = self.expected(p, temp)
            self.expected_eta_o = exp
            limit = exp - c.eff_tol + (c.eff_hysteresis if self.eff.active else 0.0)
            verdict = est.eta_o < limit
            if verdict != self.eff.active:
                self._eff_other = 0.0
            else:
                self._eff_other += dt
                if self._eff_other < c.eff_gap_s:
                    verdict = None  # a short run: pause, do not restart
        st = self.eff.update(t, verdict, dt)
        if st:
            exp = self.expected_eta_o
            why = (" (or the flow meter's gain: this circuit cannot tell them apart)"
                   if est.flow_separation == "none" else "")
            out.append(self._event(t, "efficiency", st, "alarm", est.eta_o, exp,
                                   f"eta_o {100 * est.eta_o:.1f} % vs map {100 * exp:.1f} % at "
                                   f"{p / 1e5:.0f} bar, {temp:.0f} C{why}"))
        out += self._flow_meter(t, dt, est, baseline_flow_gain)

        # leakage against the healthy baseline (referred to 40 C, so warm oil is not a leak)
        if isfinite(baseline_leak_40c) and baseline_leak_40c > 0 and sensors_ok:
            ratio = est.leak_coeff_40c / baseline_leak_40c
            for d, sev, lim in self._leak_checks:
                if not d.active and not ratio > lim:
                    d._since = math.nan  # as in the temperature check
                    continue
                cond = ratio > lim if not d.active else ratio > lim * c.leak_clear_fraction
                st = d.update(t, cond, dt)
                if st:
                    out.append(self._event(t, "leakage", st, sev, ratio, lim,
                                           f"leakage {ratio:.1f}x baseline (C_t40 {est.leak_coeff_40c:.3g} m3/(s Pa))"))
        return out


    def _flow_meter(self, t: float, dt: float, est: Estimate, g0: float) -> list[Event]:
        """The meter's gain against its baseline where the circuit separates it from pump
        leakage; the ambiguity notice where it does not."""
        c = self.config
        out: list[Event] = []
        if not math.isfinite(g0):
            return out  # still learning the baseline
        sep = est.flow_separation != "none"
        if not sep and not self.ambiguous:
            self.ambiguous = True
            out.append(Event(t, self.actuator, "ambiguity", "raised", "info", est.eta_v_sigma,
                             math.nan, "flow meter gain and pump leakage cannot be told apart on "
                             "this circuit (no low-pressure phase, relief open while lifting): "
                             f"eta_v known to +-{100 * est.eta_v_sigma:.1f} points (meter class)",
                             sensor="q_pump"))
        elif sep and self.ambiguous:
            self.ambiguous = False
            out.append(Event(t, self.actuator, "ambiguity", "cleared", "info", est.eta_v_sigma,
                             math.nan, f"flow meter gain separated from pump leakage "
                             f"({est.flow_separation})", sensor="q_pump"))
        dev = est.flow_gain / g0 - 1.0
        cond = None
        if sep:
            cond = abs(dev) > (c.meter_tol if not self.meter.active else c.meter_clear_tol)
        st = self.meter.update(t, cond, dt)
        if st:
            msg = (f"q_pump gain {100 * dev:+.1f} % off its baseline, against the "
                   f"{est.flow_separation.replace('+', ' and ').replace('_', ' ')} (flow-meter drift, "
                   "not pump wear)" if st == "raised" else "q_pump gain back within its class")
            out.append(self._event(t, "sensor_fault", st, "warning", est.flow_gain, g0, msg,
                                   sensor="q_pump"))
        return out


def _label(name: str) -> str:
    """Sensor label at the edge: ``p_pump_pa`` -> ``p_pump``."""
    for suffix in ("_pa", "_m3_per_s", "_m", "_c", "_rad_per_s", "_nm"):
        if name.endswith(suffix):
            return name[: -len(suffix)]
    return name
