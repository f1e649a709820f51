"""What the sensors would see: the plant's truth turned into noisy, biased, faulty readings.

Pure computation: arrays in, arrays out, a seeded generator per sensor so a run is repeatable
and one sensor's noise does not change when another's settings do. Quantisation to the wire's
resolution and the frame-level faults (lost frames, wrong lengths) belong to the encoder; the
resolutions are passed in from the DBC by the caller, never written here.

Sensor faults are data (``SensorFault``): dropout (the node reports the sensor faulty and the
value is NaN), stuck (the reading freezes at its last value, no fault bit: the twin must notice),
spikes (isolated outliers at a rate), bias drift (a ramp of bias over the fault's duration),
gain drift (the reading's gain moves by ``magnitude`` (relative) over ``ramp_s``, then stays
there until the fault ends: a flow meter going 8 % low).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hydrotwin.twin.sample import SENSORS

# Channels sampled at the slow (drive) rate; the rest at the fast rate.
SLOW = ("t_oil_c", "n_shaft_rad_per_s", "tq_shaft_nm")
VALUE_FAULT_KINDS = ("dropout", "stuck", "spikes", "bias_drift", "gain_drift")
FRAME_FAULT_KINDS = ("lost_frames", "wrong_length")


@dataclass(frozen=True)
class SensorSpec:
    """One sensor: white noise ``noise_abs + noise_rel |reading|`` (1 sigma), a constant bias,
    a gain error, and the physical range it can report (readings are clipped to it)."""

    noise_abs: float = 0.0
    noise_rel: float = 0.0
    bias: float = 0.0
    gain: float = 1.0
    lo: float = -np.inf
    hi: float = np.inf


def default_specs() -> dict[str, SensorSpec]:
    """Sensible defaults: pressure 0.25 % of 250 bar, flow 1 % of reading, position 0.05 mm."""
    p = SensorSpec(noise_abs=0.0025 * 250e5, lo=0.0, hi=400e5)
    return {
        "p_pump_pa": p, "p_cyl_pa": p, "p_tank_pa": p,
        "x_m": SensorSpec(noise_abs=0.05e-3, lo=0.0, hi=0.65),
        "q_pump_m3_per_s": SensorSpec(noise_rel=0.01, lo=0.0, hi=200e-3 / 60),
        "valve_cmd": SensorSpec(lo=-1.0, hi=1.0),
        "t_oil_c": SensorSpec(noise_abs=0.1, lo=-40.0, hi=150.0),
        "n_shaft_rad_per_s": SensorSpec(noise_abs=1.0 * 2 * np.pi / 60, lo=0.0, hi=700.0),
        "tq_shaft_nm": SensorSpec(noise_abs=0.2, lo=-300.0, hi=300.0),
    }


@dataclass(frozen=True)
class SensorFault:
    """A sensor fault from ``start_s`` for ``duration_s``. ``magnitude`` is the spike size or the
    bias reached at the end of a drift (SI); ``rate_hz`` the spike rate. Frame faults name a
    message instead of a sensor (``sensor`` = "pressure", "motion" or "drive")."""

    kind: str
    sensor: str
    start_s: float
    duration_s: float
    magnitude: float = 0.0
    rate_hz: float = 0.0
    ramp_s: float = 0.0  # gain_drift: time to reach ``magnitude`` (0: a step)

    @property
    def end_s(self) -> float:
        return self.start_s + self.duration_s

    def active(self, t: np.ndarray) -> np.ndarray:
        return (t >= self.start_s) & (t < self.end_s)


@dataclass
class SensorModel:
    """Turns truth chunks into readings; keeps the state that spans chunks (stuck values)."""

    specs: dict[str, SensorSpec] = field(default_factory=default_specs)
    faults: tuple[SensorFault, ...] = ()
    resolution: dict[str, float] = field(default_factory=dict)  # from the DBC, SI
    seed: int = 0

    def __post_init__(self) -> None:
        self._rng = {name: np.random.default_rng([self.seed, i]) for i, name in enumerate(SENSORS)}
        self._last: dict[str, float] = {}
        for f in self.faults:
            if f.kind not in VALUE_FAULT_KINDS + FRAME_FAULT_KINDS:
                raise ValueError(f"sensor fault kind {f.kind!r} unknown")

    def measure(self, truth: dict[str, np.ndarray]) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """Readings and per-sensor fault flags (the node's own status bits) for one chunk.

        ``truth`` has ``t_s`` and one array per name in ``SENSORS`` (true values, SI).
        Returns (values, faulty): values NaN where the node reports the sensor faulty.
        """
        t = np.asarray(truth["t_s"], dtype=float)
        values: dict[str, np.ndarray] = {}
        faulty: dict[str, np.ndarray] = {}
        for name in SENSORS:
            spec = self.specs[name]
            true = np.asarray(truth[name], dtype=float)
            rng = self._rng[name]
            noise = rng.standard_normal(t.shape) * (spec.noise_abs + spec.noise_rel * np.abs(true))
            y = spec.gain * true + spec.bias + noise
            bad = np.zeros(t.shape, dtype=bool)
            for f in self.faults:
                if f.sensor != name:
                    continue
                on = f.active(t)
                if not on.any():
                    continue
                if f.kind == "bias_drift":
                    frac = np.clip((t - f.start_s) / max(f.duration_s, 1e-9), 0.0, 1.0)
                    y = y + np.where(on, f.magnitude * frac, 0.0)
                elif f.kind == "gain_drift":
                    frac = (np.clip((t - f.start_s) / f.ramp_s, 0.0, 1.0) if f.ramp_s > 0
                            else np.ones(t.shape))
                    y = y + np.where(on, f.magnitude * frac * spec.gain * true, 0.0)
                elif f.kind == "spikes":
                    hit = on & (rng.random(t.shape) < f.rate_hz * _dt(t))
                    y = y + np.where(hit, f.magnitude * rng.choice([-1.0, 1.0], t.shape), 0.0)
                elif f.kind == "dropout":
                    bad |= on
            y = np.clip(y, spec.lo, spec.hi)
            res = self.resolution.get(name)
            if res:
                y = np.round(y / res) * res
            for f in self.faults:
                if f.sensor == name and f.kind == "stuck":
                    y = self._stick(name, y, f.active(t))
            if len(y):
                self._last[name] = float(y[-1])
            values[name] = np.where(bad, np.nan, y)
            faulty[name] = bad
        return values, faulty

    def _stick(self, name: str, y: np.ndarray, on: np.ndarray) -> np.ndarray:
        """Hold the reading at its value just before the fault began (across chunks)."""
        if not on.any():
            return y
        y = y.copy()
        idx = np.flatnonzero(on)
        first = idx[0]
        held = y[first - 1] if first > 0 else self._last.get(name, y[first])
        y[on] = held
        return y


def _dt(t: np.ndarray) -> float:
    return float(np.median(np.diff(t))) if len(t) > 1 else 1e-3
