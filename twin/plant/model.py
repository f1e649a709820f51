"""The plant's equations: one right-hand side shared by the fast integrator's checks, scipy, and
the vectorised truth outputs (pure numpy/math, no I/O).

States y = (p_s, p_A, x, v, T, s, s_u): pump-line and cap-chamber gauge pressure (Pa), piston
position (m) and velocity (m/s), oil temperature (C), directional-valve spool position (-1..1,
first-order lag on the command) and unloading-valve opening (0..1, first-order lag).

Circuit (NOTES.md): fixed-displacement pump Q_p = D n - C_p p_s mu(40 C)/mu(T) (Eq. 7 for mu);
shaft torque D p_s / (2 pi eta_m(T)) with eta_m from Eq. (9), offset form (``physics``);
relief valve, linear in overpressure with a softplus corner; meter-in / meter-out valve as a
regularised turbulent orifice (``physics.orifice_flow``); unloading valve pump line -> tank;
chamber V_A = V0 + A_p x with Eq. (2) including the leakage C_t p_A (Eq. 1); piston Eq. (3)
with end stops (spring + penetration-ramped damper, force >= 0); cavitation make-up flow below
the floor on both pressures; lumped oil temperature heated by every loss, cooled to ambient.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from hydrotwin.twin.params import Params
from hydrotwin.twin.physics import ETA_FLOOR


class Consts(NamedTuple):
    """Flat SI constants of the plant, derived once from ``Params``."""

    area: float
    stroke: float
    v0: float
    v_line: float
    beta: float
    q_th: float
    cp40: float
    ct40: float
    damping: float
    k_stop: float
    c_stop: float
    d_stop: float
    g: float
    p_tank: float
    p_floor: float
    k_cav: float
    p_crack: float
    k_relief: float  # Pa -> m3/s slope above cracking
    w_relief: float
    kv: float  # C_d A_max sqrt(2/rho)
    d0sq: float  # regularisation dp^2 of the orifices
    c_vleak: float
    ku: float  # C_d A_unload sqrt(2/rho)
    tau_valve: float
    tau_unload: float
    alpha: float
    t_visc_ref: float  # T_0 of Eq. (7): leakage coefficients are given at this temperature
    eta_m0: float
    k_mu: float
    mu_offset: float  # 1.0 for the offset form of Eq. (9), 0.0 for the literal one
    t_map_ref: float
    heat_cap: float
    ua: float
    t_thermostat: float
    omega: float
    displacement: float


def consts_from(p: Params) -> Consts:
    cyl, fl, pu, rv, va = p.cylinder, p.fluid, p.pump, p.relief, p.valve
    root = math.sqrt(2.0 / fl.density_kg_per_m3)
    return Consts(
        area=cyl.area_m2, stroke=cyl.stroke_m, v0=cyl.dead_volume_m3, v_line=pu.line_volume_m3,
        beta=fl.bulk_modulus_pa, q_th=pu.theoretical_flow_m3_per_s,
        cp40=pu.leak_coeff_m3_per_s_pa, ct40=cyl.leak_coeff_m3_per_s_pa,
        damping=cyl.damping_n_s_per_m, k_stop=cyl.end_stop_stiffness_n_per_m,
        c_stop=cyl.end_stop_damping_n_s_per_m, d_stop=cyl.end_stop_damping_depth_m,
        g=p.load.gravity_m_per_s2, p_tank=fl.tank_pressure_pa, p_floor=fl.cavitation_floor_pa,
        k_cav=fl.cavitation_coeff_m3_per_s_pa, p_crack=rv.crack_pa,
        k_relief=rv.full_flow_m3_per_s / rv.override_pa, w_relief=rv.smoothing_pa,
        kv=va.discharge_coeff * va.area_max_m2 * root, d0sq=va.laminar_dp_pa ** 2,
        c_vleak=va.leak_coeff_m3_per_s_pa, ku=va.discharge_coeff * p.unloader.area_m2 * root,
        tau_valve=va.time_constant_s, tau_unload=p.unloader.time_constant_s,
        alpha=fl.alpha_per_c, t_visc_ref=fl.viscosity_ref_temp_c,
        eta_m0=p.efficiency.eta_m0, k_mu=p.efficiency.k_mu,
        mu_offset=1.0 if p.efficiency.form == "offset" else 0.0,
        t_map_ref=p.efficiency.ref_temp_c, heat_cap=p.thermal.heat_capacity_j_per_k,
        ua=p.thermal.cooler_conductance_w_per_k, t_thermostat=p.thermal.thermostat_c,
        omega=pu.speed_rad_per_s, displacement=pu.displacement_m3_per_rev)


class _Scalar:
    sqrt = staticmethod(math.sqrt)
    exp = staticmethod(math.exp)
    log1p = staticmethod(math.log1p)
    maximum = staticmethod(max)
    minimum = staticmethod(min)


class _Array:
    sqrt = staticmethod(np.sqrt)
    exp = staticmethod(np.exp)
    log1p = staticmethod(np.log1p)
    maximum = staticmethod(np.maximum)
    minimum = staticmethod(np.minimum)


def _orifice(k, dp, d0sq):
    """Regularised turbulent orifice: k dp / (dp^2 + d0^2)^(1/4) (= physics.orifice_flow)."""
    return k * dp / (dp * dp + d0sq) ** 0.25


def model(y, inp, c: Consts, m=_Scalar) -> dict:
    """All flows (m3/s), forces (N), powers (W) and derivatives at state ``y`` and inputs ``inp``.

    ``inp`` = (valve_cmd, unload_cmd, mass_kg, seal_factor, pump_wear_factor, cooler_factor,
    ambient_c). Works on floats (``m=_Scalar``) or on numpy arrays (``m=_Array``).
    """
    ps, pa, x, v, temp, s, su = y
    cmd, unload, mass, seal, wear, cooler, ambient = inp
    lk = m.exp(c.alpha * (temp - c.t_visc_ref))  # mu(40 C) / mu(T), Eq. (7)
    cp = c.cp40 * wear * lk
    ct = c.ct40 * seal * lk
    q_th = c.q_th
    q_pump = q_th - cp * ps
    zr = (ps - c.p_tank - c.p_crack) / c.w_relief
    q_relief = c.k_relief * c.w_relief * (m.maximum(zr, 0.0) + m.log1p(m.exp(-abs(zr))))
    sp = m.maximum(s, 0.0)
    sn = m.maximum(-s, 0.0)
    dp_in = ps - pa
    dp_out = pa - c.p_tank
    dp_un = ps - c.p_tank
    q_in = _orifice(c.kv * sp, dp_in, c.d0sq)
    q_out = _orifice(c.kv * sn, dp_out, c.d0sq)
    q_unload = _orifice(c.ku * su, dp_un, c.d0sq)
    q_vleak = c.c_vleak * dp_in
    q_cleak = ct * dp_out
    q_cav_s = c.k_cav * m.maximum(c.p_floor - ps, 0.0)
    q_cav_a = c.k_cav * m.maximum(c.p_floor - pa, 0.0)
    vol_a = c.v0 + c.area * x
    d_top = m.maximum(x - c.stroke, 0.0)
    d_bot = m.maximum(-x, 0.0)
    f_top = m.maximum(c.k_stop * d_top + c.c_stop * d_top / (d_top + c.d_stop) * v, 0.0)
    f_bot = m.maximum(c.k_stop * d_bot - c.c_stop * d_bot / (d_bot + c.d_stop) * v, 0.0)
    dps = c.beta / c.v_line * (q_pump - q_relief - q_unload - q_in - q_vleak + q_cav_s)
    dpa = c.beta / vol_a * (q_in + q_vleak - q_out - q_cleak - c.area * v + q_cav_a)
    acc = (c.area * pa - mass * c.g - c.damping * v - f_top + f_bot) / mass
    mu_ratio = m.exp(-c.alpha * (temp - c.t_map_ref))  # mu(T)/mu_ref, Eq. (7)
    eta_m = m.minimum(m.maximum(c.eta_m0 * (1.0 - c.k_mu * (mu_ratio - c.mu_offset)), ETA_FLOOR), 1.0)
    p_shaft = q_th * ps / eta_m
    losses = {
        "pump_friction": q_th * ps * (1.0 / eta_m - 1.0),
        "pump_leak": cp * ps * ps,
        "relief": q_relief * dp_un,
        "unload": q_unload * dp_un,
        "valve": (q_in + q_vleak) * dp_in + q_out * dp_out,
        "cyl_leak": q_cleak * dp_out,
        "damping": c.damping * v * v,
        "end_stop": (f_top - c.k_stop * d_top) * v - (f_bot - c.k_stop * d_bot) * v,
        "cavitation": q_cav_s * (c.p_tank - ps) + q_cav_a * (c.p_tank - pa),
    }
    heat = sum(losses.values())
    thermo = m.minimum(m.maximum((temp - c.t_thermostat) / 2.0, 0.0), 1.0)
    p_cool = c.ua * cooler * thermo * (temp - ambient)
    dtemp = (heat - p_cool) / c.heat_cap
    return {
        "dy": (dps, dpa, v, acc, dtemp, (cmd - s) / c.tau_valve, (unload - su) / c.tau_unload),
        "lk": lk, "cp": cp, "ct": ct, "q_pump": q_pump, "q_relief": q_relief, "q_in": q_in,
        "q_out": q_out, "q_unload": q_unload, "q_vleak": q_vleak, "q_cleak": q_cleak,
        "q_cav_s": q_cav_s, "q_cav_a": q_cav_a, "f_top": f_top, "f_bot": f_bot,
        "eta_m": eta_m, "p_shaft": p_shaft, "losses": losses, "heat": heat, "p_cool": p_cool,
        "thermo": thermo, "acc": acc,
    }


def rhs(y, inp, c: Consts) -> tuple[float, ...]:
    """dy/dt at one state (floats): the ODE the integrator solves and scipy checks."""
    return model(tuple(float(v) for v in y), tuple(float(v) for v in inp), c)["dy"]


__all__ = ["Consts", "consts_from", "model", "rhs"]
