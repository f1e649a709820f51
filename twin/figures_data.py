"""The data of the paper's Figs. 2-4 as they should have been drawn (pure; drawing is in
``hydrotwin.adapters.figures``). Everything comes from the same physics as ``twin/report.py``
(``design_point``), so the figures and the report's rows agree by construction and by test.

- Fig. 2: eta_o over pump pressure 100-220 bar and oil temperature 20-70 C from Eqs. (6)-(9),
  offset reading and literal reading, with the numbers behind the paper's claims that fail
  (where the peak is, the slope in %-points per C, the flatness below and above 150 bar).
- Fig. 3: the step response the paper set up, a flow step into Eqs. (2)+(3) from rest at the
  static load pressure (the leakage term of Eq. 2 included), with its damping, overshoot and
  the time it spends below the cavitation floor; and the real circuit's response
  (``real_response`` of a plant run: relief valve, 150 ms valve ramp).
- Fig. 4: the loss breakdown at the design point (friction, leakage, throttling, relief,
  cylinder friction, useful) beside the paper's split.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.integrate import solve_ivp

from hydrotwin.twin import physics as ph
from hydrotwin.twin.params import Params
from hydrotwin.twin.report import design_point

P_RANGE_BAR = (100.0, 220.0)
T_RANGE_C = (20.0, 70.0)


@dataclass(frozen=True)
class SurfaceData:
    p_bar: np.ndarray  # (n_p,)
    t_c: np.ndarray  # (n_t,)
    eta_o: np.ndarray  # (n_p, n_t), offset reading (the default)
    eta_o_literal: np.ndarray  # (n_p, n_t), Eqs. (8)-(9) as printed
    design_p_bar: float
    design_t_c: float
    design_eta_o: float
    design_eta_o_literal: float
    peak_p_bar: float  # where the offset surface is highest (a corner, not the design point)
    peak_t_c: float
    peak_eta_o: float
    slope_pts_per_c: float  # d eta_o / dT at the design point, %-points per C (paper: -0.05)
    slope_below_150: float  # mean |d eta_o / dP| below and above 150 bar, points per 10 bar
    slope_above_150: float


def surface(params: Params | None = None, n_p: int = 61, n_t: int = 51) -> SurfaceData:
    """Fig. 2: eta_o(P, T) on a grid from Eqs. (7)-(9) (both readings) and the claims' numbers."""
    p = params or Params()
    eff, fl = p.efficiency, p.fluid
    p_bar = np.linspace(*P_RANGE_BAR, n_p)
    t_c = np.linspace(*T_RANGE_C, n_t)
    PP, TT = np.meshgrid(p_bar * 1e5, t_c, indexing="ij")
    eta = np.asarray(ph.efficiency_map(PP, TT, eff, fl)[2])
    lit = np.asarray(ph.efficiency_map(PP, TT, replace(eff, form="literal"), fl)[2])
    d = design_point(p)
    i, j = np.unravel_index(int(np.argmax(eta)), eta.shape)
    # slope at the design point by a central difference of the physics (1 C either side)
    pd, td = p.design.pressure_pa, eff.ref_temp_c
    e_hi = float(ph.efficiency_map(pd, td + 1.0, eff, fl)[2])
    e_lo = float(ph.efficiency_map(pd, td - 1.0, eff, fl)[2])
    dedp = np.abs(np.diff(eta, axis=0)) / np.diff(p_bar)[:, None] * 10.0 * 100.0  # pts / 10 bar
    mid = 0.5 * (p_bar[1:] + p_bar[:-1])
    return SurfaceData(
        p_bar=p_bar, t_c=t_c, eta_o=eta, eta_o_literal=lit,
        design_p_bar=pd / 1e5, design_t_c=td, design_eta_o=d["eta_o"],
        design_eta_o_literal=d["eta_o_literal"],
        peak_p_bar=float(p_bar[i]), peak_t_c=float(t_c[j]), peak_eta_o=float(eta[i, j]),
        slope_pts_per_c=100.0 * (e_hi - e_lo) / 2.0,
        slope_below_150=float(dedp[mid < 150.0].mean()), slope_above_150=float(dedp[mid > 150.0].mean()))


@dataclass(frozen=True)
class StepData:
    t_s: np.ndarray
    v_m_per_s: np.ndarray
    p_bar: np.ndarray
    v_steady_m_per_s: float
    p_steady_bar: float
    flow_m3_per_s: float
    omega_n: float  # rad/s
    zeta: float  # B alone (the report's damping_ratio)
    zeta_leak: float  # with Eq. (2)'s leakage term
    overshoot_pct: float  # velocity, measured on the trace
    p_min_bar: float
    p_max_bar: float
    cavitating_s: float  # time below the cavitation floor (the linear model ignores it)
    settle_2pct_s: float  # last time |v - v_ss| > 2 % of v_ss


def paper_step(params: Params | None = None, flow_m3_per_s: float = 7.5e-4,
               duration_s: float = 3.0, n: int = 6001) -> StepData:
    """Fig. 3 as the paper set it up: Eqs. (2)+(3), V_t = A_p L, a flow step from rest at the
    static load pressure; solved with scipy's DOP853 at tight tolerance (the system is lightly
    damped but not stiff)."""
    p = params or Params()
    cyl, fl, load = p.cylinder, p.fluid, p.load
    area, v_t = cyl.area_m2, cyl.swept_volume_m3
    m, g, b, ct = load.mass_kg, load.gravity_m_per_s2, cyl.damping_n_s_per_m, cyl.leak_coeff_m3_per_s_pa
    p0 = float(ph.static_load_pressure(m, g, area))

    def rhs(_t, y):
        dp, v = y
        return [float(ph.pressure_rate(fl.bulk_modulus_pa, v_t, flow_m3_per_s, area, v, ct, dp)),
                float(ph.acceleration(m, area, dp, m * g, b, v))]

    t = np.linspace(0.0, duration_s, n)
    sol = solve_ivp(rhs, (0.0, duration_s), [p0, 0.0], method="DOP853", t_eval=t,
                    rtol=1e-10, atol=[1.0, 1e-12])
    dp, v = sol.y
    # steady state of Eqs. (1)-(3): Q = A v + C_t p, A p = m g + B v
    v_ss = (flow_m3_per_s - ct * m * g / area) / (area + ct * b / area)
    p_ss = (m * g + b * v_ss) / area
    d = design_point(p)
    off = np.abs(v - v_ss) > 0.02 * v_ss
    return StepData(
        t_s=t, v_m_per_s=v, p_bar=dp / 1e5, v_steady_m_per_s=v_ss, p_steady_bar=p_ss / 1e5,
        flow_m3_per_s=flow_m3_per_s, omega_n=d["omega_n"], zeta=d["zeta"], zeta_leak=d["zeta_leak"],
        overshoot_pct=100.0 * (float(v.max()) - v_ss) / v_ss,
        p_min_bar=float(dp.min()) / 1e5, p_max_bar=float(dp.max()) / 1e5,
        cavitating_s=float(np.sum(dp < fl.cavitation_floor_pa) * (t[1] - t[0])),
        settle_2pct_s=float(t[np.flatnonzero(off)[-1]]) if off.any() else 0.0)


@dataclass(frozen=True)
class RealStepData:
    t_s: np.ndarray
    v_m_per_s: np.ndarray
    p_cyl_bar: np.ndarray
    p_pump_bar: np.ndarray
    q_relief_lpm: np.ndarray
    v_steady_m_per_s: float
    overshoot_pct: float
    settle_2pct_s: float  # after the valve command starts


def real_response(truth: dict, t_end_s: float | None = None) -> RealStepData:
    """Fig. 3's other half from a plant run of a valve opening (``hydrotwin.twin.plant`` arrays):
    the piston's velocity and the pressures with the relief valve and the valve's ramp, up to
    ``t_end_s`` (default: before the piston nears its top stop)."""
    t = np.asarray(truth["t_s"], dtype=float)
    x, v = np.asarray(truth["x_m"]), np.asarray(truth["v_m_per_s"])
    keep = x < 0.45 if t_end_s is None else t <= t_end_s
    keep &= np.cumsum(~keep) == 0  # up to the first row that fails
    t, v = t[keep], v[keep]
    late = t > t[-1] - 0.3
    v_ss = float(np.median(v[late]))
    off = np.abs(v - v_ss) > 0.02 * abs(v_ss)
    return RealStepData(
        t_s=t, v_m_per_s=v, p_cyl_bar=np.asarray(truth["p_cyl_pa"])[keep] / 1e5,
        p_pump_bar=np.asarray(truth["p_pump_pa"])[keep] / 1e5,
        q_relief_lpm=np.asarray(truth["q_relief_m3_per_s"])[keep] * 6e4,
        v_steady_m_per_s=v_ss, overshoot_pct=100.0 * (float(v.max()) - v_ss) / v_ss,
        settle_2pct_s=float(t[np.flatnonzero(off)[-1]]) if off.any() else 0.0)


@dataclass(frozen=True)
class LossData:
    names: tuple[str, ...]
    kw: tuple[float, ...]  # recomputed, in ``names`` order; they sum to the input
    input_kw: float
    paper_names: tuple[str, ...]
    paper_kw: tuple[float, ...]
    system_efficiency: float  # useful / input
    pump_efficiency: float  # the paper's 82 %


def losses(params: Params | None = None) -> LossData:
    """Fig. 4: where the design point's 16.5 kW go, recomputed, beside the paper's split.

    Friction and leakage from the pump (Eq. 5, ``physics.loss_split``); throttling Q (P - p_load)
    in the directional valve; relief 0 (the whole 45 L/min reaches the cylinder while it moves);
    the cylinder's power Q p_load splits into useful m g v and damping B v^2 (Eq. 3).
    """
    p = params or Params()
    d = design_point(p)
    q, v = p.design.flow_m3_per_s, d["velocity"]
    useful = p.load.mass_kg * p.load.gravity_m_per_s2 * v
    damping = p.cylinder.damping_n_s_per_m * v * v
    names = ("pump friction", "pump leakage", "valve throttling", "relief", "cylinder friction",
             "useful (m g v)")
    # Q p_load,moving = v (m g + B v) = useful + damping: the split closes on P_in
    kw = tuple(x / 1e3 for x in (d["friction_loss"], d["leakage_loss"], d["throttling_loss"], 0.0,
                                 damping, useful))
    return LossData(
        names=names, kw=kw, input_kw=d["input_power"] / 1e3,
        paper_names=("friction", "leakage", "hydraulic output (called useful)"),
        paper_kw=(1.26, 1.74, 13.5),  # Table III
        system_efficiency=d["system_efficiency"], pump_efficiency=d["eta_o"])


__all__ = ["surface", "paper_step", "real_response", "losses", "SurfaceData", "StepData",
           "RealStepData", "LossData"]
