"""Fixed-step TR-BDF2 for the plant (L-stable, 2nd order), written for speed in plain Python.

Per step h (1 ms by default): a trapezoidal stage to t + gamma h then a BDF2 stage to t + h
(gamma = 2 - sqrt 2). The spool and unloader lags are linear and solved in closed form per
stage; the stiff hydraulic-mechanical part (p_s, p_A, v, with x eliminated through the stage
formula x = x_b + c v) is a 3x3 Newton solve with the analytic Jacobian, which is tridiagonal
(dp_s/dt does not depend on v), so no matrix library is called. The oil temperature is slow
(time constant minutes): it is advanced by the trapezoidal rule from the losses at both ends of
the step, with the viscosity of the step's start inside the step.

The equations are the same as ``hydrotwin.twin.plant.model.model`` (the Radau test in
``tests/test_plant.py`` compares this integrator with scipy on that shared model); a Newton
solve that does not converge retries the step with sub-steps.
"""

from __future__ import annotations

import math

import numpy as np

from hydrotwin.twin.plant.model import Consts

GAMMA = 2.0 - math.sqrt(2.0)
_A2 = 1.0 / (GAMMA * (2.0 - GAMMA))
_B2 = (1.0 - GAMMA) ** 2 / (GAMMA * (2.0 - GAMMA))
_C2 = (1.0 - GAMMA) / (2.0 - GAMMA)
TOL_P_PA = 0.5
TOL_V_M_PER_S = 1e-8
MAX_NEWTON = 12
# local error constant of TR-BDF2 (y(t+h) - y_exact = C h^3 y''') and the default tolerances
# of the local error estimate: a step whose estimate exceeds them is redone in sub-steps
_C_LTE = (_A2 * GAMMA**3 / 2 + _C2 - 1.0 / 3.0) / 2.0
_EST = 2.0 * _C_LTE
LOCAL_TOL_P_PA = 1e3
LOCAL_TOL_V_M_PER_S = 2e-6


class NewtonFailure(RuntimeError):
    pass


def make_stepper(c: Consts, tol_p_pa: float = LOCAL_TOL_P_PA,
                 tol_v_m_per_s: float = LOCAL_TOL_V_M_PER_S):
    """Return ``step(y, f, h, inp_a, inp_g, inp_b) -> (y_new, f_new, err)``.

    ``err`` is the local error estimate relative to the tolerances (> 1: redo in sub-steps).

    ``y`` = [p_s, p_A, x, v, T, s, s_u, heat_W]; ``f`` = (dp_s/dt, dp_A/dt, dv/dt) at y;
    ``inp_*`` = (valve_cmd, unload_cmd, mass, seal, wear, cooler, ambient) at the step's
    start, at t + gamma h and at its end.
    """
    area, stroke, v0, beta = c.area, c.stroke, c.v0, c.beta
    bs = c.beta / c.v_line
    q_th, cp40, ct40, damping = c.q_th, c.cp40, c.ct40, c.damping
    k_stop, c_stop, d_stop, g = c.k_stop, c.c_stop, c.d_stop, c.g
    p_tank, p_floor, k_cav = c.p_tank, c.p_floor, c.k_cav
    p_crack, k_relief, w_relief = c.p_crack, c.k_relief, c.w_relief
    kw = k_relief * w_relief
    kv, d0sq, c_vleak, ku = c.kv, c.d0sq, c.c_vleak, c.ku
    tau_v, tau_u = c.tau_valve, c.tau_unload
    alpha, t_ref, t_map = c.alpha, c.t_visc_ref, c.t_map_ref
    eta_m0, k_mu, mu_off = c.eta_m0, c.k_mu, c.mu_offset
    heat_cap, ua, t_th = c.heat_cap, c.ua, c.t_thermostat
    exp, log1p = math.exp, math.log1p
    inv_tol_p, inv_tol_v = 1.0 / tol_p_pa, 1.0 / tol_v_m_per_s

    def solve(ps, pa, v, zb1, zb2, zb3, xb, cc, s, su, mass, cp, ct, eta_m, want_heat):
        """Newton on z = z_b + cc f(z); returns (ps, pa, v, x, f1, f2, f3, heat)."""
        kin = kv * s if s > 0.0 else 0.0
        kout = -kv * s if s < 0.0 else 0.0
        kun = ku * su
        inv_m = 1.0 / mass
        w = mass * g
        for _ in range(MAX_NEWTON):
            x = xb + cc * v
            va = v0 + area * x
            q_pump = q_th - cp * ps
            zr = (ps - p_tank - p_crack) / w_relief
            if zr > 0.0:
                e = exp(-zr)
                q_rel = kw * (zr + log1p(e))
                dq_rel = k_relief / (1.0 + e)
            else:
                e = exp(zr)
                q_rel = kw * log1p(e)
                dq_rel = k_relief * e / (1.0 + e)
            dpi = ps - pa
            q2 = dpi * dpi + d0sq
            r = q2 ** -0.25
            q_in = kin * dpi * r
            gi = kin * (0.5 * dpi * dpi + d0sq) * r / q2 + c_vleak
            dpo = pa - p_tank
            q2 = dpo * dpo + d0sq
            r = q2 ** -0.25
            q_out = kout * dpo * r
            go = kout * (0.5 * dpo * dpo + d0sq) * r / q2
            dpu = ps - p_tank
            q2 = dpu * dpu + d0sq
            r = q2 ** -0.25
            q_un = kun * dpu * r
            gu = kun * (0.5 * dpu * dpu + d0sq) * r / q2
            q_vl = c_vleak * dpi
            q_cl = ct * dpo
            if ps < p_floor:
                q_cs = k_cav * (p_floor - ps)
                dcs = k_cav
            else:
                q_cs = dcs = 0.0
            if pa < p_floor:
                q_ca = k_cav * (p_floor - pa)
                dca = k_cav
            else:
                q_ca = dca = 0.0
            f_top = f_bot = df_stop = 0.0
            d_top = x - stroke
            if d_top > 0.0:
                den = d_top + d_stop
                rr = d_top / den
                f_top = k_stop * d_top + c_stop * rr * v
                if f_top > 0.0:
                    df_stop = (k_stop + c_stop * d_stop / (den * den) * v) * cc + c_stop * rr
                else:
                    f_top = 0.0
            else:
                d_top = 0.0
            d_bot = -x
            if d_bot > 0.0:
                den = d_bot + d_stop
                rr = d_bot / den
                f_bot = k_stop * d_bot - c_stop * rr * v
                if f_bot > 0.0:
                    df_stop += (k_stop - c_stop * d_stop / (den * den) * v) * cc + c_stop * rr
                else:
                    f_bot = 0.0
            else:
                d_bot = 0.0
            ba = beta / va
            f1 = bs * (q_pump - q_rel - q_un - q_in - q_vl + q_cs)
            net = q_in + q_vl - q_out - q_cl - area * v + q_ca
            f2 = ba * net
            f3 = (area * pa - w - damping * v - f_top + f_bot) * inv_m
            # residuals and the tridiagonal Newton matrix I - cc J
            r1 = ps - zb1 - cc * f1
            r2 = pa - zb2 - cc * f2
            r3 = v - zb3 - cc * f3
            m11 = 1.0 - cc * bs * (-cp - dq_rel - gu - gi - dcs)
            m12 = -cc * bs * gi
            m21 = -cc * ba * gi
            m22 = 1.0 - cc * ba * (-gi - go - ct - dca)
            m23 = cc * (ba * area + area * cc / va * f2)
            m32 = -cc * area * inv_m
            m33 = 1.0 + cc * (damping + df_stop) * inv_m
            l2 = m21 / m11
            m22 -= l2 * m12
            r2 -= l2 * r1
            l3 = m32 / m22
            m33 -= l3 * m23
            r3 -= l3 * r2
            d3 = -r3 / m33
            d2 = (-r2 - m23 * d3) / m22
            d1 = (-r1 - m12 * d2) / m11
            ps += d1
            pa += d2
            v += d3
            if abs(d1) < TOL_P_PA and abs(d2) < TOL_P_PA and abs(d3) < TOL_V_M_PER_S:
                break
        else:
            raise NewtonFailure("plant: Newton did not converge")
        x = xb + cc * v
        if not want_heat:
            return ps, pa, v, x, (ps - zb1) / cc, (pa - zb2) / cc, (v - zb3) / cc, 0.0
        heat = (q_th * ps * (1.0 / eta_m - 1.0) + cp * ps * ps + (q_rel + q_un) * dpu
                + (q_in + q_vl) * dpi + q_out * dpo + q_cl * dpo + damping * v * v
                + (f_top - k_stop * d_top) * v - (f_bot - k_stop * d_bot) * v
                + q_cs * (p_tank - ps) + q_ca * (p_tank - pa))
        return ps, pa, v, x, (ps - zb1) / cc, (pa - zb2) / cc, (v - zb3) / cc, heat

    def step(y, f, h, ia, ig, ib):
        ps, pa, x, v, temp, s, su, heat0 = y
        f1, f2, f3 = f
        lk = exp(alpha * (temp - t_ref))
        eta_m = eta_m0 * (1.0 - k_mu * (exp(-alpha * (temp - t_map)) - mu_off))
        eta_m = min(max(eta_m, 1e-6), 1.0)
        # stage 1: trapezoid to t + gamma h
        c1 = 0.5 * GAMMA * h
        sg = (s + c1 * (ia[0] - s) / tau_v + c1 * ig[0] / tau_v) / (1.0 + c1 / tau_v)
        sug = (su + c1 * (ia[1] - su) / tau_u + c1 * ig[1] / tau_u) / (1.0 + c1 / tau_u)
        zb1, zb2, zb3 = ps + c1 * f1, pa + c1 * f2, v + c1 * f3
        xb = x + c1 * v
        psg, pag, vg, xg, e1, e2, e3, _ = solve(
            ps + 2 * c1 * f1, pa + 2 * c1 * f2, v + 2 * c1 * f3, zb1, zb2, zb3, xb, c1,
            sg, sug, ig[2], cp40 * ig[4] * lk, ct40 * ig[3] * lk, eta_m, False)
        # stage 2: BDF2 through t, t + gamma h, t + h
        c2 = _C2 * h
        s1 = (_A2 * sg - _B2 * s + c2 * ib[0] / tau_v) / (1.0 + c2 / tau_v)
        su1 = (_A2 * sug - _B2 * su + c2 * ib[1] / tau_u) / (1.0 + c2 / tau_u)
        zb1, zb2, zb3 = _A2 * psg - _B2 * ps, _A2 * pag - _B2 * pa, _A2 * vg - _B2 * v
        xb = _A2 * xg - _B2 * x
        k = (1.0 - GAMMA) / GAMMA
        ps1, pa1, v1, x1, g1, g2, g3, heat1 = solve(
            psg + k * (psg - ps), pag + k * (pag - pa), vg + k * (vg - v), zb1, zb2, zb3, xb,
            c2, s1, su1, ib[2], cp40 * ib[4] * lk, ct40 * ib[3] * lk, eta_m, True)
        # oil temperature: trapezoid, cooler implicit
        thermo = min(max((temp - t_th) / 2.0, 0.0), 1.0)
        ga = ua * ia[5] * thermo / heat_cap
        gb = ua * ib[5] * thermo / heat_cap
        rhs0 = heat0 / heat_cap - ga * (temp - ia[6])
        t1 = (temp + 0.5 * h * (rhs0 + heat1 / heat_cap + gb * ib[6])) / (1.0 + 0.5 * h * gb)
        # local error ~ C h^3 y''' from the three stage derivatives (second divided difference)
        q = _EST * h
        err = max(abs(q * ((g1 - e1) / (1.0 - GAMMA) - (e1 - f1) / GAMMA)) * inv_tol_p,
                  abs(q * ((g2 - e2) / (1.0 - GAMMA) - (e2 - f2) / GAMMA)) * inv_tol_p,
                  abs(q * ((g3 - e3) / (1.0 - GAMMA) - (e3 - f3) / GAMMA)) * inv_tol_v)
        return (ps1, pa1, x1, v1, t1, s1, su1, heat1), (g1, g2, g3), err

    return step


def run_steps(step, y, f, h: float, inp_start: np.ndarray, inp_stage: np.ndarray,
              inp_end: np.ndarray, out: np.ndarray, substep):
    """Advance ``len(out)`` steps of size h. Row k of ``inp_start``, ``inp_stage``, ``inp_end``
    holds step k's inputs at its start, at t + gamma h and at its end (7 columns); row k of
    ``out`` gets the 8 values of y after step k. ``substep(k, y, f, start, end) -> (y, f)``
    redoes step k in pieces when the error estimate exceeds the tolerance or Newton fails."""
    a_rows = inp_start.tolist()
    g_rows = inp_stage.tolist()
    b_rows = inp_end.tolist()
    rows = []
    append = rows.append
    for k in range(len(out)):
        ia, ib = a_rows[k], b_rows[k]
        try:
            y1, f1, err = step(y, f, h, ia, g_rows[k], ib)
        except (NewtonFailure, ZeroDivisionError, OverflowError):
            err = math.inf
        if err > 1.0:
            y1, f1 = substep(k, y, f, ia, ib)
        y, f = y1, f1
        append(y)
    if rows:
        out[:] = rows
    return y, f
