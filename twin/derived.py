"""What the twin derives from one block and its estimate: the expected readings and the loss split.

Computed by the twin for its ``Output`` (``hydrotwin.twin.actuator``) when a sink first asks for
them (only the dashboard does), so every sink shows the same numbers and the same physics as the
filter:

- expected cap pressure from Eq. (3) solved for dP as the filter's measurement model has it,
  (m (g + a) + B v) / A_p (``hydrotwin.twin.estimator.h_cap_pressure``), sigma from the payload's;
- expected pump flow g_q eta_v D n (the flow meter's model, pump side of Eq. 1);
- expected shaft torque D p_s / (2 pi eta_m) (Eq. 5 on the shaft);
- the loss split of Table III / Fig. 4 done correctly: P_in = D n p_s / eta_m; friction
  P_in (1 - eta_m), pump leakage P_in eta_m (1 - eta_v) (``physics.loss_split``); of the pump's
  delivery Q_p p_s, the cylinder takes Q_in = A_p v while lifting, at p_A (to_cylinder) after the
  valve throttled it from p_s (throttling); the rest goes over the relief valve (or the unloader).

All SI (Pa, m3/s, N m, W); NaN where an input is missing. Pure: no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from hydrotwin.twin.blocks import CH, Block
from hydrotwin.twin.estimator import IA, Estimate
from hydrotwin.twin.params import Params

LOSS_NAMES = ("friction", "leakage", "throttling", "relief", "to_cylinder")
# |valve command| below this is closed (the estimator's ``closed_cmd``)
CLOSED_CMD = 0.005


@dataclass(frozen=True)
class Derived:
    """Expected readings with one-sigma bands and the loss split of one block (SI)."""

    p_cyl_pa: float  # Eq. (3): (m (g + a) + B v) / A_p
    p_cyl_sigma_pa: float
    q_pump_m3_per_s: float  # g_q eta_v D n
    q_pump_sigma_m3_per_s: float
    tq_shaft_nm: float  # D p_s / (2 pi eta_m)
    tq_shaft_sigma_nm: float
    input_w: float  # D n p_s / eta_m (= n times the expected torque)
    friction_w: float
    leakage_w: float
    throttling_w: float
    relief_w: float
    to_cylinder_w: float

    def losses_w(self) -> tuple[float, ...]:
        """The split in ``LOSS_NAMES`` order."""
        return (self.friction_w, self.leakage_w, self.throttling_w, self.relief_w,
                self.to_cylinder_w)


def derive(block: Block, est: Estimate | None, params: Params,
           filter_state=None) -> Derived | None:
    """The derived quantities of one block; None before the filter has an estimate.

    ``filter_state`` is the filter's state vector after this block (for the acceleration that
    Eq. (3) needs); without it the acceleration is taken as 0 (steady Eq. 3).
    """
    if est is None:
        return None
    return derive_at(block, est, params, float(filter_state[IA]) if filter_state is not None else 0.0)


def derive_at(block: Block, est: Estimate | None, params: Params, acc: float) -> Derived | None:
    """``derive`` with the filter's acceleration ``acc`` (m/s2) given as a number: what the twin
    keeps with each output to derive it later, when a sink asks (``Output.derived``)."""
    if est is None:
        return None
    nan = math.nan
    m = block.mean.tolist()  # Python floats: numpy scalar arithmetic costs ~10x, every block
    cyl, pump, load = params.cylinder, params.pump, params.load
    g, area = load.gravity_m_per_s2, cyl.area_m2
    d_rad = pump.displacement_m3_per_rev / (2.0 * math.pi)
    p_cyl = (est.payload_kg * (g + acc) + cyl.damping_n_s_per_m * est.v_m_per_s) / area
    s_p = abs(g + acc) * est.payload_sigma_kg / area

    n_rad = m[CH["n_shaft_rad_per_s"]]
    q_th = d_rad * n_rad if math.isfinite(n_rad) else nan
    q_est = est.flow_gain * est.eta_v * q_th
    s_q = est.flow_gain * q_th * est.eta_v_sigma
    p_s = est.p_pump_pa
    em = est.eta_m
    tq = d_rad * p_s / em if em > 0 else nan
    s_tq = abs(tq) * est.eta_m_sigma / em if em > 0 else nan

    f_loss = l_loss = thr = relief = to_cyl = p_in = nan
    if math.isfinite(q_th) and math.isfinite(p_s) and em > 0:
        p_in = q_th * max(p_s, 0.0) / em
        # physics.loss_split in scalar math (numpy's per-call cost on 0-d arrays, every block)
        f_loss, l_loss = p_in * (1.0 - em), p_in * em * (1.0 - est.eta_v)
        q_meas = m[CH["q_pump_m3_per_s"]]
        p_a = m[CH["p_cyl_pa"]]
        valve = m[CH["valve_cmd"]]
        q_p = q_meas if math.isfinite(q_meas) else q_est
        lifting = math.isfinite(valve) and valve > CLOSED_CMD
        q_in = min(max(area * est.v_m_per_s, 0.0), max(q_p, 0.0)) if lifting else 0.0
        p_a_use = p_a if math.isfinite(p_a) else p_cyl
        thr = q_in * max(p_s - p_a_use, 0.0)
        to_cyl = q_in * max(p_a_use, 0.0)
        relief = max(q_p - q_in, 0.0) * max(p_s, 0.0)
    return Derived(p_cyl_pa=p_cyl, p_cyl_sigma_pa=s_p, q_pump_m3_per_s=q_est,
                   q_pump_sigma_m3_per_s=s_q, tq_shaft_nm=tq, tq_shaft_sigma_nm=s_tq,
                   input_w=p_in, friction_w=f_loss, leakage_w=l_loss, throttling_w=thr,
                   relief_w=relief, to_cylinder_w=to_cyl)
