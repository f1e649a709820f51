"""The same model as twin/estimator.py, in filterpy's UnscentedKalmanFilter: the reference the
fast EKF is graded against (no analytic Jacobians, no sequential scalar updates, the sigma
points carry the nonlinearity).

It reuses the EKF object only for its inputs (held readings, valve timing, dp/dt window) so
both filters see exactly the same information per block; the estimation itself is filterpy's.
"""

from __future__ import annotations

import math

import numpy as np
from filterpy.common import Q_continuous_white_noise
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

from hydrotwin.twin.blocks import CH
from hydrotwin.twin.estimator import IA, ICP, ICT, IEM, IG, IM, IV, IX, RINGING_VAR_RATIO, Estimator
from hydrotwin.twin.params import Params

# filterpy factors P by Cholesky each step: the UKF runs on states scaled to order one (mm, mm/s,
# m/s^2, 100 kg, ...) so P's condition number stays far from 1e16
SCALE = np.array([1e-3, 1e-3, 1.0, 100.0, 1.0, 1.0, 0.01, 0.01])
BIG = 1e30  # marks a measurement that is not available this block (left out of the update)


class UkfReference:
    def __init__(self, params: Params) -> None:
        self.p = params
        self.ekf = Estimator(params)  # for its initial state, noise levels and input handling
        c = self.ekf.cfg
        self.c = c
        pts = MerweScaledSigmaPoints(8, alpha=0.5, beta=2.0, kappa=0.0)
        self.ukf = UnscentedKalmanFilter(dim_x=8, dim_z=7, dt=0.02, hx=self._hx, fx=self._fx,
                                         points=pts)
        self.started = False
        self.t_last = math.nan

    @staticmethod
    def _fx(zs, dt):
        x = zs * SCALE
        y = x.copy()
        y[IX] += x[IV] * dt + 0.5 * x[IA] * dt * dt
        y[IV] += x[IA] * dt
        return y / SCALE

    def _hx(self, zs, p_s=0.0, n_rad=0.0, r_mu=1.0, p_a=0.0, dpdt=0.0, use=None):
        x = zs * SCALE
        cyl, g = self.p.cylinder, self.p.load.gravity_m_per_s2
        area, d = self.ekf.area, self.ekf.d_per_rad
        # the same bounds the EKF keeps its log states in (sigma points may stray past them)
        cp = math.exp(min(max(x[ICP], math.log(1e-15)), math.log(1e-9))) * r_mu
        ct = math.exp(min(max(x[ICT], math.log(1e-15)), math.log(1e-9))) * r_mu
        vol = cyl.dead_volume_m3 + area * x[IX]
        h = np.array([
            x[IX],
            (x[IM] * (g + x[IA]) + cyl.damping_n_s_per_m * x[IV]) / area,
            x[IG] * (d * n_rad - cp * p_s),
            d * p_s / max(x[IEM], 1e-3),
            -area * x[IV] - ct * p_a - vol / self.p.fluid.bulk_modulus_pa * dpdt,
            x[IV],  # pinned on a stop: v = 0 and a = 0, as the EKF's stop constraint
            x[IA],
        ])
        return h if use is None else h[use]

    def _Q(self, dt):
        c = self.c
        q = np.zeros((8, 8))
        q[:3, :3] = Q_continuous_white_noise(3, dt, c.jerk_psd)  # white jerk
        q[IM, IM] = c.q_payload * dt
        q[ICT, ICT] = c.q_ln_ct * dt
        q[ICP, ICP] = c.q_ln_cp * dt
        q[IEM, IEM] = c.q_eta_m * dt
        q[IG, IG] = c.q_gain * dt
        return q

    def step(self, b):
        """Returns (eta_v, eta_m, payload_kg, C_t40) after this block, or None before start."""
        ekf, c, m = self.ekf, self.c, b.mean
        cnt = np.maximum(b.count, 1)
        if not self.started:
            if not math.isfinite(m[CH["x_m"]]):
                return None
            ekf._init(b)
            self.ukf.x = ekf.x / SCALE
            self.ukf.P = ekf.P / np.outer(SCALE, SCALE)
            self.started = True
            self.t_last = b.t_mid_s
        dt = b.t_mid_s - self.t_last
        dt = dt if math.isfinite(dt) and dt > 0 else 0.02
        self.t_last = b.t_mid_s
        self.ukf.Q = self._Q(dt) / np.outer(SCALE, SCALE)
        self.ukf.predict(dt=dt)
        # inputs exactly as the EKF derives them
        for name in ("t_oil_c", "n_shaft_rad_per_s", "p_pump_pa", "valve_cmd"):
            if math.isfinite(m[CH[name]]):
                ekf._last_good[CH[name]] = m[CH[name]]
        t_oil = ekf._last_good[CH["t_oil_c"]]
        n_rad = ekf._last_good[CH["n_shaft_rad_per_s"]]
        valve = ekf._last_good[CH["valve_cmd"]]
        valve = 0.0 if not math.isfinite(valve) else valve
        if abs(valve - ekf._valve_prev) > c.closed_cmd:
            ekf._t_valve_change = b.t_s
        ekf._valve_prev = valve
        r_mu = ekf._mu_ratio(t_oil) if math.isfinite(t_oil) else 1.0
        p_s = m[CH["p_pump_pa"]]
        # the EKF's cap-pressure window, through its kernels
        dpdt, s_dpdt, p_a, _ = ekf._k.window_push_fit(*ekf._p_hist, b.t_s, m[CH["p_cyl_pa"]],
                                                      ekf._sigma_block, RINGING_VAR_RATIO)
        x = self.ukf.x * SCALE
        stroke = self.p.cylinder.stroke_m
        x_now = m[CH["x_m"]] if math.isfinite(m[CH["x_m"]]) else x[IX]
        near_stop = x_now < c.stop_margin_m or x_now > stroke - c.stop_margin_m
        z = np.zeros(7)
        R = np.full(7, BIG)
        hx_args = dict(p_s=p_s if math.isfinite(p_s) else 0.0,
                       n_rad=n_rad if math.isfinite(n_rad) else 0.0, r_mu=r_mu,
                       p_a=p_a if math.isfinite(p_a) else 0.0,
                       dpdt=dpdt if math.isfinite(dpdt) else 0.0)
        pred = self._hx(self.ukf.x, **hx_args)
        z[:] = pred  # unavailable measurements: no innovation, no weight
        if math.isfinite(m[CH["x_m"]]):
            z[0], R[0] = m[CH["x_m"]], c.sigma_x_m**2 / cnt[CH["x_m"]]
        if math.isfinite(m[CH["p_cyl_pa"]]) and not near_stop:
            z[1] = m[CH["p_cyl_pa"]]
            R[1] = c.sigma_p_pa**2 / cnt[CH["p_cyl_pa"]] + c.sigma_p_model_pa**2
        q = m[CH["q_pump_m3_per_s"]]
        if math.isfinite(q) and math.isfinite(n_rad) and math.isfinite(p_s):
            z[2], R[2] = q, (c.sigma_q_rel * q) ** 2 / cnt[CH["q_pump_m3_per_s"]]
        tq = m[CH["tq_shaft_nm"]]
        if math.isfinite(tq) and math.isfinite(p_s) and p_s > c.min_p_torque_pa:
            z[3], R[3] = tq, c.sigma_tq_nm**2 / cnt[CH["tq_shaft_nm"]]
        closed = abs(valve) < c.closed_cmd and (b.t_s - ekf._t_valve_change) > c.settle_s + 0.2
        if closed and math.isfinite(p_a) and math.isfinite(dpdt) and p_a > 1e5:
            vol = self.p.cylinder.dead_volume_m3 + ekf.area * x[IX]
            z[4] = 0.0
            R[4] = (vol / self.p.fluid.bulk_modulus_pa * s_dpdt) ** 2 + c.sigma_cont_m3_per_s**2
        p_cap = m[CH["p_cyl_pa"]]
        weight = x[IM] * self.p.load.gravity_m_per_s2
        if math.isfinite(p_cap):
            up = p_cap * ekf.area
            pinned = ((x_now > stroke - c.stop_margin_m and up > weight * (1 + c.stop_force_margin))
                      or (x_now < c.stop_margin_m and up < weight * (1 - c.stop_force_margin)))
        else:
            pinned = near_stop
        if pinned:
            z[5], R[5] = 0.0, c.sigma_v_stop_m_per_s**2
            z[6], R[6] = 0.0, 1e-2
        use = np.flatnonzero(R < BIG)
        if len(use):
            self.ukf.update(z[use], R=np.diag(R[use]), use=use, **hx_args)
        # keep P symmetric and its smallest eigenvalue positive (filterpy factors it each step)
        Pm = 0.5 * (self.ukf.P + self.ukf.P.T)
        w, V = np.linalg.eigh(Pm)
        self.ukf.P = (V * np.maximum(w, 1e-18 + 1e-12 * w.max())) @ V.T
        xu = self.ukf.x * SCALE
        xu[IEM] = min(max(xu[IEM], 0.05), 1.0)
        xu[ICT] = min(max(xu[ICT], math.log(1e-15)), math.log(1e-9))
        xu[ICP] = min(max(xu[ICP], math.log(1e-15)), math.log(1e-9))
        xu[IG] = min(max(xu[IG], 0.5), 1.5)
        self.ukf.x = xu / SCALE
        q_th = ekf.d_per_rad * n_rad if math.isfinite(n_rad) else math.nan
        eta_v = 1.0 - math.exp(xu[ICP]) * r_mu * (p_s if math.isfinite(p_s) else 0.0) / q_th
        return eta_v, float(xu[IEM]), float(xu[IM]), math.exp(xu[ICT])
