"""The EKF: analytic Jacobians, accuracy against filterpy's UKF on the same model, robustness."""

import math

import numpy as np
import pytest

from hydrotwin.twin import estimator as E
from hydrotwin.twin.blocks import N_CH, Block
from hydrotwin.twin.estimator import Estimator
from hydrotwin.twin.params import Params
from hydrotwin.adapters.rig.scenario_files import load_builtin
from hydrotwin.twin.actuator import ActuatorTwin, TwinConfig

from ukf_reference import UkfReference

P = Params()
AREA = P.cylinder.area_m2
DPR = P.pump.displacement_m3_per_rev / (2 * math.pi)


def numeric_row(f, x, eps=1e-7):
    row = np.zeros(8)
    for i in range(8):
        d = np.zeros(8)
        step = eps * max(1.0, abs(x[i]))
        d[i] = step
        row[i] = (f(x + d) - f(x - d)) / (2 * step)
    return row


X0 = np.array([0.21, -0.0006, 0.3, 512.0, math.log(2.3e-12), math.log(3.3e-12), 0.874, 1.004])


@pytest.mark.parametrize("model", [
    lambda x: E.h_cap_pressure(x, AREA, 9.81, 1000.0),
    lambda x: E.h_pump_flow(x, DPR, 157.08, 179e5, 1.12),
    lambda x: E.h_torque(x, DPR, 184e5),
    lambda x: E.h_continuity(x, AREA, 0.3e-3, 1.5e9, 1.12, 17.4e5, -3.1e5),
])
def test_analytic_jacobians_match_finite_differences(model):
    h, H = model(X0)
    num = numeric_row(lambda x: model(x)[0], X0)
    assert np.allclose(H, num, rtol=1e-5, atol=1e-12 * max(1.0, abs(h)))


def test_torque_model_is_eq5():
    # P_in = P_h / (eta_v eta_m) with P_h = Q_p p and Q_p = eta_v D n: T = P_in / omega
    x = X0.copy()
    h, _ = E.h_torque(x, DPR, 180e5)
    omega = 157.08
    eta_v = 0.93
    p_h = eta_v * DPR * omega * 180e5
    assert h == pytest.approx(p_h / (eta_v * x[E.IEM]) / omega)




@pytest.mark.parametrize("scenario,duration", [("seal-failure", 100.0)])
def test_ekf_is_as_accurate_as_filterpys_ukf(scenario, duration):
    """Same blocks into both filters; graded on the plant's truth."""
    from hydrotwin.adapters.rig.runner import Bench
    from hydrotwin.adapters.rig.evaluation import FrameArrays
    from hydrotwin.adapters.runtime.decode import can_array_columns

    bench = Bench(None, load_builtin(scenario), seed=5)
    twin = ActuatorTwin("node1", bench.plant.params, TwinConfig())
    ukf = UkfReference(bench.plant.params)
    enc = FrameArrays(1)
    rows = []
    truth_t, truth = [], {k: [] for k in ("eta_v", "eta_m", "payload_kg", "leak_coeff_40c_m3_per_s_pa")}
    for chunk in bench.chunks(duration, 10.0):
        cols, _ = can_array_columns(*enc.encode(chunk), [1])
        truth_t.append(chunk.t_s)
        for k in truth:
            truth[k].append(chunk.truth[k])
        for c in cols:
            for o in twin.feed_arrays(c.seq, c.t_s, c.values, c.faulty, c.clock):
                u = ukf.step(o.block)
                if o.estimate is not None and u is not None:
                    e = o.estimate
                    rows.append((e.t_s, e.eta_v, e.eta_m, e.payload_kg, e.leak_coeff_40c, *u,
                                 e.loaded))
    R = np.array(rows)
    tt = np.concatenate(truth_t)
    idx = np.clip(np.searchsorted(tt, R[:, 0]), 0, len(tt) - 1)
    tr = {k: np.concatenate(v)[idx] for k, v in truth.items()}
    settle = (R[:, 0] > 20) & (R[:, 9] > 0.5)
    errs = {}
    for name, ie, iu, key, rel in (("eta_v", 1, 5, "eta_v", False), ("eta_m", 2, 6, "eta_m", False),
                                  ("payload", 3, 7, "payload_kg", True),
                                  ("leak", 4, 8, "leak_coeff_40c_m3_per_s_pa", True)):
        t = tr[key][settle]
        scale = t if rel else 1.0
        e_ekf = float(np.median(np.abs(R[settle, ie] - t) / scale))
        e_ukf = float(np.median(np.abs(R[settle, iu] - t) / scale))
        errs[name] = (e_ekf, e_ukf)
        # as accurate: within 20 % of the UKF's error, or both negligible
        assert e_ekf <= 1.2 * e_ukf + (0.002 if not rel else 0.01), (name, e_ekf, e_ukf)
    assert errs["eta_v"][0] < 0.01 and errs["eta_m"][0] < 0.01 and errs["payload"][0] < 0.05


def _block(t, mean, count=20):
    return Block(t_s=t, t_mid_s=t - 0.0095, first_seq=int(t * 1000), expected=20, received=count,
                 mean=np.asarray(mean, float), count=np.full(N_CH, count),
                 faulty=np.zeros(N_CH, bool), stuck=np.zeros(N_CH, bool))


def test_garbage_and_dropouts_never_give_nan_and_keep_p_positive_definite():
    est = Estimator(P)
    rng = np.random.default_rng(0)
    healthy = [0.25, 179e5, 18.3e5, 0.0, 45 / 6e4, 1.0, 45.0, 157.08, 104.0]
    t = 0.0
    for k in range(3000):
        t += 0.02
        m = np.array(healthy, float) * (1 + 0.01 * rng.standard_normal(N_CH))
        m[0], m[1] = healthy[1], healthy[2]  # p_pump, p_cyl in SENSORS order
        m[3] = 0.25 + 0.26 * (k % 50) * 0.02
        r = rng.random()
        if r < 0.2:
            m[rng.integers(0, N_CH, 3)] = np.nan  # dropouts
        elif r < 0.25:
            m[rng.integers(0, N_CH)] = rng.choice([1e12, -1e12, 0.0, 1e-30])  # garbage
        e = est.step(_block(t, m))
        if e is not None:
            for v in (e.eta_m, e.payload_kg, e.leak_coeff_40c, e.flow_gain, e.x_m):
                assert math.isfinite(v)
        if est.started:
            assert np.allclose(est.P, est.P.T)
            assert np.all(np.linalg.eigvalsh(est.P) > -1e-9 * np.abs(est.P).max())


def _badly_scaled_covariance(rng) -> np.ndarray:
    """A covariance like the filter's at a precise position reading: variances from 1e-10 (x, m2)
    to 1e4 (payload, kg2), correlated."""
    scale = np.sqrt([1e-10, 4e-5, 1.6e-2, 1.2e2, 1.6e-2, 3.9e-4, 1.6e-6, 9e-7])
    a = rng.standard_normal((8, 8))
    corr = a @ a.T + 8 * np.eye(8)
    d = np.sqrt(np.diag(corr))
    return corr / np.outer(d, d) * np.outer(scale, scale)


def test_actual_covariance_stays_symmetric_and_positive_through_suboptimal_gains():
    """``_Ph`` through thousands of updates whose gain is not optimal for it (position readings
    precise to microns beside a payload known to +-10 kg, the meter's gain a consider state):
    exactly symmetric and positive definite. Its product form A Ph A', left unsymmetrised, grew
    an asymmetry (its two triangles round differently, and a gain that is not Ph's own does not
    damp the difference) until P was indefinite where _Ph became P at a separation."""
    rng = np.random.default_rng(3)
    est = Estimator(P)
    est.P = _badly_scaled_covariance(rng)
    est._Ph = est.P.copy()
    est._Ph[E.IG, E.IG] *= 4.0
    for k in range(3000):
        est._predict(0.02)
        est._update("x", 1e-6 * rng.standard_normal(), E.IX, 1e-12, (), math.inf)
        H = np.zeros(8)
        H[E.ICP], H[E.IG] = -5e-5, 7.5e-4
        est._update("q_pump", 1e-7 * rng.standard_normal(), H, 3e-12, (), math.inf,
                    consider=E.IG)
        assert (est._Ph == est._Ph.T).all(), k
    d = np.sqrt(np.diag(est._Ph))
    assert np.linalg.eigvalsh(est._Ph / np.outer(d, d)).min() > 0
    est._separate()
    assert (est.P == est.P.T).all()


def test_a_move_of_c_p_faster_than_its_random_walk_is_handed_to_the_meters_gain():
    """Between two lifts the meter's reading moves C_p, its gain taken as known (a pump wears
    slowly: ln C_p walks at ``q_ln_cp``). A move since the last separation past the gate for
    that walk is no pump's: C_p goes back to its separated value and the gain takes the move,
    the meter's predicted reading unchanged, its variance re-opened. A move within the walk
    stays the pump's."""
    healthy = [179e5, 18.3e5, 2e5, 0.25, 0.0, 45 / 6e4, 1.0, 45.0, 157.08]
    est = Estimator(P)
    est.step(_block(10.0, healthy))
    c, n_rad, p_s, r_mu = est.cfg, 157.08, 184e5, 1.0
    q_th = est.d_per_rad * n_rad
    lcp0 = float(est.x[E.ICP])
    est._lcp_sep, est._vcp_sep, est._t_piston = lcp0, 1e-4, 10.0
    t = 20.0
    limit = math.sqrt(c.gate * (1e-4 + c.q_ln_cp * (t - 10.0)))

    def meter(x):
        return x[E.IG] * (q_th - math.exp(x[E.ICP]) * r_mu * p_s)

    est.x[E.ICP] = lcp0 + 0.9 * limit  # within the walk: the pump's
    x0 = est.x.copy()
    est._fast_move(t, q_th, p_s, r_mu)
    assert (est.x == x0).all()
    for sign in (1.0, -1.0):  # the meter reading low (C_p up), or high (C_p down)
        est.x[E.ICP], est.x[E.IG] = lcp0 + sign * 1.1 * limit, 1.0
        before = meter(est.x)
        est._fast_move(t, q_th, p_s, r_mu)
        assert est.x[E.ICP] == lcp0
        assert meter(est.x) == pytest.approx(before, rel=1e-12)
        assert (est.x[E.IG] < 1.0) == (sign > 0)
        # the gain re-opened, uncorrelated: the next lift's piston learns it
        assert est.P[E.IG, E.IG] == E.RESET_VAR[E.IG]
        assert not est.P[E.IG, :E.IG].any() and (est.P == est.P.T).all()
        # C_p as uncertain as at the separation, with its walk since: the variance it took
        # from the meter since then is handed over with the move
        assert est.P[E.ICP, E.ICP] == pytest.approx(1e-4 + c.q_ln_cp * (t - 10.0), rel=1e-12)
        assert not est.P[E.ICP, :E.ICP].any()
