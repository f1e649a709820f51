"""Where a run's energy went: the shaft input and its split, from a series of blocks (pure).

A ``Trace`` is the run as the twin saw it, one row per 20 ms block (SI): measured pump and cap
pressure, pump flow, valve command, oil temperature, shaft speed and torque, and the filter's
piston velocity, payload (Eq. 3's m), cylinder leakage C_t and pump mechanical efficiency.

Power of each part of the circuit (W), each from its own physics:

- shaft input          P_in = T n (measured torque x speed)
- pump friction        P_in - D n p_s: torque beyond the ideal D p_s / 2 pi (Eqs. 5, 6)
- pump leakage         (D n - Q_p) p_s: the pump's internal leakage at p_s (Eq. 8's eta_v)
- cylinder inflow      Q_in = A_p v + C_t p_A while lifting (Eq. 1), at most Q_p
- relief / unloading   (Q_p - Q_in) p_s: delivery that does not reach the cylinder
- throttling           Q_in (p_s - p_A): the directional valve's drop while lifting
- cylinder leakage     C_t p_A^2 (Eq. 1's leakage term)
- cylinder friction    B v^2 (Eq. 3's damping)
- useful work          m g v while lifting (payload x lift)

Their sum differs from P_in by A_p v p_A - m g v - B v^2 = m a v (Eq. 3): kinetic energy, zero
over a stroke, plus any disagreement between the measured pressure and the estimated payload;
``Balance.closure`` is that residual over the input. The energy a lowering stroke throttles to
tank, m g |v|, comes from the load, not the shaft: it is reported apart (``lowering_j``), as
what an accumulator could recover.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hydrotwin.twin.params import Params

CLOSED_CMD = 0.005  # |valve command| below this is closed (the estimator's closed_cmd)
LOSS_KEYS = ("pump_friction", "pump_leakage", "relief", "throttling", "cylinder_leakage",
             "cylinder_friction")


@dataclass(frozen=True)
class Trace:
    """One actuator's run, one row per block (SI; NaN where a reading is missing)."""

    t_s: np.ndarray
    p_pump_pa: np.ndarray
    p_cyl_pa: np.ndarray
    q_pump_m3_per_s: np.ndarray
    valve_cmd: np.ndarray
    t_oil_c: np.ndarray
    n_shaft_rad_per_s: np.ndarray
    tq_shaft_nm: np.ndarray
    v_m_per_s: np.ndarray
    payload_kg: np.ndarray
    leak_coeff: np.ndarray  # C_t at the oil temperature
    eta_m: np.ndarray  # the pump's mechanical efficiency (estimated)

    def __len__(self) -> int:
        return len(self.t_s)

    @property
    def lifting(self) -> np.ndarray:
        return np.nan_to_num(self.valve_cmd) > CLOSED_CMD

    @property
    def lowering(self) -> np.ndarray:
        return (np.nan_to_num(self.valve_cmd) < -CLOSED_CMD) & (np.nan_to_num(self.v_m_per_s) < 0)


def step_widths(t_s: np.ndarray) -> np.ndarray:
    """The time each row stands for: midpoints between rows (a block is a mean over its span),
    the ends as wide as their neighbour."""
    t = np.asarray(t_s, dtype=float)
    if len(t) < 2:
        return np.zeros(len(t))
    mid = 0.5 * (t[1:] + t[:-1])
    edges = np.concatenate([[t[0] - (mid[0] - t[0])], mid, [t[-1] + (t[-1] - mid[-1])]])
    return np.diff(edges)


def energy_j(power_w: np.ndarray, t_s: np.ndarray) -> float:
    """Integral of a power series over the run (missing rows count as 0)."""
    return float(np.sum(np.nan_to_num(np.asarray(power_w, dtype=float)) * step_widths(t_s)))


def cumulative_j(power_w: np.ndarray, t_s: np.ndarray) -> np.ndarray:
    """Running integral of a power series (J at each row's end)."""
    return np.cumsum(np.nan_to_num(np.asarray(power_w, dtype=float)) * step_widths(t_s))


def cylinder_inflow(tr: Trace, params: Params) -> np.ndarray:
    """Q_in = A_p v + C_t p_A while lifting (Eq. 1), 0 with the valve closed or lowering, and
    never more than the pump delivers."""
    area = params.cylinder.area_m2
    q = np.nan_to_num(area * np.maximum(tr.v_m_per_s, 0.0)
                      + np.nan_to_num(tr.leak_coeff) * np.maximum(np.nan_to_num(tr.p_cyl_pa), 0.0))
    q = np.where(tr.lifting, q, 0.0)
    q_p = np.nan_to_num(tr.q_pump_m3_per_s, nan=np.inf)
    return np.minimum(q, np.maximum(q_p, 0.0))


def theoretical_flow(tr: Trace, params: Params) -> np.ndarray:
    """D n (m3/s), NaN where the speed is missing."""
    return params.pump.displacement_m3_per_rev / (2.0 * math.pi) * tr.n_shaft_rad_per_s


@dataclass(frozen=True)
class Balance:
    """The recorded run's energy (J); None where the recording cannot say (no torque, no speed)."""

    duration_s: float
    input_j: float | None
    useful_j: float
    losses_j: dict[str, float | None]
    lowering_j: float  # potential energy throttled to tank while lowering (from the load)
    missing: tuple[str, ...]  # channels the recording lacks
    power_w: dict[str, np.ndarray]  # per row: "input", "useful" and every loss

    @property
    def residual_j(self) -> float | None:
        """Input minus useful work minus every loss (Eq. 3's m a v and the model's error)."""
        if self.input_j is None or any(v is None for v in self.losses_j.values()):
            return None
        return self.input_j - self.useful_j - sum(self.losses_j.values())

    @property
    def closure(self) -> float | None:
        """|residual| / input."""
        r = self.residual_j
        return None if r is None or not self.input_j else abs(r) / self.input_j


def _has(a: np.ndarray, frac: float = 0.5) -> bool:
    return bool(len(a)) and float(np.mean(np.isfinite(a))) >= frac


def balance(tr: Trace, params: Params) -> Balance:
    """The energy balance of a recorded run (see the module docstring for each term)."""
    g = params.load.gravity_m_per_s2
    p_s = np.maximum(np.nan_to_num(tr.p_pump_pa), 0.0)
    p_a = np.maximum(np.nan_to_num(tr.p_cyl_pa), 0.0)
    v = np.nan_to_num(tr.v_m_per_s)
    lift = tr.lifting
    missing = tuple(name for name, a in (("shaft torque", tr.tq_shaft_nm),
                                         ("shaft speed", tr.n_shaft_rad_per_s),
                                         ("pump flow", tr.q_pump_m3_per_s)) if not _has(a))
    q_th = theoretical_flow(tr, params)
    q_p = np.nan_to_num(tr.q_pump_m3_per_s)
    q_in = cylinder_inflow(tr, params)
    ct = np.nan_to_num(tr.leak_coeff)
    power: dict[str, np.ndarray] = {
        "useful": np.where(lift, np.nan_to_num(tr.payload_kg) * g * np.maximum(v, 0.0), 0.0),
        "relief": np.maximum(q_p - q_in, 0.0) * p_s,
        "throttling": q_in * np.maximum(p_s - p_a, 0.0),
        "cylinder_leakage": np.where(lift, ct * p_a * p_a, 0.0),
        "cylinder_friction": np.where(lift, params.cylinder.damping_n_s_per_m * v * v, 0.0),
    }
    have_n = "shaft speed" not in missing
    have_tq = have_n and "shaft torque" not in missing
    if have_tq:
        power["input"] = tr.tq_shaft_nm * tr.n_shaft_rad_per_s
        power["pump_friction"] = power["input"] - q_th * p_s
    if have_n:
        power["pump_leakage"] = np.maximum(q_th - q_p, 0.0) * p_s
    t = tr.t_s
    losses = {k: (energy_j(power[k], t) if k in power else None) for k in LOSS_KEYS}
    lowering = np.where(tr.lowering, np.nan_to_num(tr.payload_kg) * g * np.abs(v), 0.0)
    return Balance(
        duration_s=float(np.sum(step_widths(t))),
        input_j=energy_j(power["input"], t) if have_tq else None,
        useful_j=energy_j(power["useful"], t), losses_j=losses,
        lowering_j=energy_j(lowering, t), missing=missing, power_w=power)
