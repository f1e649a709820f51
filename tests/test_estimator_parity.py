"""The filter's fast arithmetic against a straightforward reference of the same math.

``Estimator`` computes its covariance algebra with ``ndarray.dot``, pushes and fits a block's
three windows (the cap's and the pump line's dp/dt, the positions' speed) in one kernel call,
passes the state to the measurement models as Python floats and builds
its ``Estimate`` without the frozen dataclass's ``__init__``. ``Reference`` below overrides the
hot helpers with the plain textbook forms (``F @ P @ F.T + Q``; ``P @ H``, ``H P H' + R`` and
``P - (PH')(PH')'/S`` per scalar update; each regression's sums over its own window of (t, p)
pairs). Every estimate of real blocks (a seal stepping on a circuit whose relief is shut while
lifting: Eq. 6, its resets and the lift-end test; a flow meter stepping 6.6 % low on the
paper's circuit: the meter's one-sided run, and between lifts the gain taken as known, the
step released to it and C_p's fast move handed to it; the paper's circuit lifting against an
open relief: the meter's gain taken as known and the estimate's actual covariance beside it; a
recording with sensor faults: rejections, dropouts) must agree within 1e-9 relative (summation
order only), with the same rejections.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from benchmarks.kernel_agreement import FLOORS
from benchmarks.kernel_agreement import close as _close
from hydrotwin.adapters.rig.evaluation import FrameArrays
from hydrotwin.adapters.rig.runner import Bench
from hydrotwin.adapters.runtime.decode import can_array_columns
from hydrotwin.adapters.runtime.replay_source import ReplaySource
from hydrotwin.twin import estimator as E
from hydrotwin.twin.actuator import Twin, TwinConfig
from hydrotwin.twin.params import Params
from hydrotwin.twin.plant.family import draw

REC = Path(__file__).resolve().parents[1] / "recordings"


def _joseph(P, K, H, R):
    """(I - K H) P (I - K H)' + K R K', symmetrised: the covariance after gain K, any K."""
    IKH = np.eye(8) - np.outer(K, H)
    M = IKH @ P @ IKH.T
    return (M + M.T) / 2 + np.outer(K, K) * R


class Reference(E.Estimator):
    """The same filter with its helpers written the plain way."""

    def __init__(self, *a, **kw) -> None:
        super().__init__(*a, **kw)
        self._windows: dict[int, list[tuple[float, float]]] = {}
        self.one_sided_reopens = 0
        self.consider_updates = 0
        self.releases = 0
        self.handed = 0
        self.staged = 0

    def _fast_move(self, *a) -> None:  # the same scalar code; counted when it hands a move over
        g0 = self.x[E.IG]
        super()._fast_move(*a)
        self.handed += self.x[E.IG] != g0

    def _predict(self, dt: float, held: bool = False) -> None:
        x0, P0 = self.x.copy(), self.P.copy()
        Ph0 = None if self._Ph is None else self._Ph.copy()
        super()._predict(dt, held)  # builds F and Q for this dt and regime; then x = F x, P = F P F' + Q
        self.x = self._F @ x0
        self.P = self._F @ P0 @ self._F.T + self._q
        if Ph0 is not None:
            self._Ph = self._F @ Ph0 @ self._F.T + self._q

    def _update(self, name, y, H, R, informs, gate=None, one_sided=False, consider=None,
                release=False) -> bool:
        if not (math.isfinite(y) and math.isfinite(R)):
            return False
        H = np.eye(8)[H] if isinstance(H, int) else np.array(H, dtype=float)  # a dense row
        H_true = H.copy()
        if consider is not None:  # the estimate takes it as known; _Ph keeps its uncertainty
            self.consider_updates += 1
            if self._Ph is None:
                self._Ph = self.P.copy()
            H[consider] = 0.0
        PHt = self.P @ H
        S = float(H @ PHt) + R
        if not S > 0:
            return False
        S_true = S if self._Ph is None else float(H_true @ self._Ph @ H_true) + R
        persists = False
        if y * y / S_true > (self.cfg.gate if gate is None else gate):
            self._reject_run[name] += 1
            self.rejects[name] += 1
            if self._reject_run[name] < self.gate_reset:
                return False
            persists = True
        elif one_sided:  # a run beyond meter_run_sigma on one side, its length signed by side
            side = 1 if y > 0 else -1
            # (release: judged by P, the consider state taken as known)
            if y * y / (S if release else S_true) > self.cfg.meter_run_sigma ** 2:
                self._meter_run = self._meter_run + side if self._meter_run * side >= 0 else side
            else:
                self._meter_run = 0
            if abs(self._meter_run) >= self.gate_reset:
                persists, self._meter_run = True, 0
                self.one_sided_reopens += 1
        if persists and consider is not None and release:  # the change is the consider state's
            self.releases += 1
            self.P, self._Ph, H, consider = self._Ph, None, H_true, None
        if persists:
            for i in informs:
                self.P[i, i] = max(self.P[i, i], E.RESET_VAR[i])
                if self._Ph is not None:
                    self._Ph[i, i] = max(self._Ph[i, i], E.RESET_VAR[i])
            PHt = self.P @ H
            S = float(H @ PHt) + R
        self._reject_run[name] = 0
        dx = PHt * (y / S)
        big = max(abs(dx[E.ICT]), abs(dx[E.ICP]))
        f = 1.0
        if big > self.cfg.max_log_step:  # a staged step: the gain f K
            f = self.cfg.max_log_step / big
            dx *= f
        if consider is not None:  # a consider state: its gain zeroed (test_consider_update_...)
            dx[consider] = 0.0
        self.x += dx
        K = PHt * (f / S)  # the gain taken (a consider state's row zeroed)
        if consider is not None:
            K[consider] = 0.0
        if f == 1.0:
            u = PHt / math.sqrt(S)
            var_c = None if consider is None else self.P[consider, consider]
            self.P -= np.outer(u, u)
            if consider is not None:
                self.P[consider, consider] = var_c
        else:  # a staged step: the Joseph form of the gain taken, as products
            self.P = _joseph(self.P, K, H, R)
            self.staged += 1
        if self._Ph is not None:  # Joseph form of this (for _Ph non-optimal) gain, true H
            self._Ph = _joseph(self._Ph, K, H_true, R)
        return True

    def _sanitise(self) -> None:
        self._clamp()
        if not (np.isfinite(self.x).all() and np.isfinite(self.P).all()
                and (self._Ph is None or np.isfinite(self._Ph).all())):
            self.started = False
            return
        d = self.P.diagonal()
        if d.min() <= 0:
            self.P = self.P + np.diag(np.where(d <= 0, 1e-12 - d, 0.0))
        if self._Ph is not None and self._Ph.diagonal().min() <= 0:
            d = self._Ph.diagonal()
            self._Ph = self._Ph + np.diag(np.where(d <= 0, 1e-12 - d, 0.0))

    def _window(self, h, t, p, noise):
        """Push (t, p) on the plain window ``h`` and fit it: (full, slope, sigma, mean, rings)."""
        win = self._windows.setdefault(id(h), [])
        if not math.isfinite(p):  # a gap: the window starts again
            win.clear()
            return False, math.nan, math.nan, math.nan, False
        win.append((t, p))
        if len(win) > self.dpdt_n:
            del win[0]
        if len(win) < self.dpdt_n:
            return False, math.nan, math.nan, math.nan, False
        n = self.dpdt_n
        t_mean = sum(a for a, _ in win) / n
        p_mean = sum(b for _, b in win) / n
        sxx = sum((a - t_mean) ** 2 for a, _ in win)
        sxy = sum((a - t_mean) * (b - p_mean) for a, b in win)
        if sxx <= 0:
            return True, math.nan, math.nan, math.nan, False
        slope = sxy / sxx
        # the slope's standard error: the larger of the noise's and the scatter's about the line
        rss = sum((b - p_mean - slope * (a - t_mean)) ** 2 for a, b in win)
        var = max(noise**2, rss / (n - 2))
        return True, slope, math.sqrt(var / sxx), p_mean, var > E.RINGING_VAR_RATIO * noise**2

    def _block_windows(self, t, p_cap, p_pump, t_x, x):
        _, dpdt, s_dpdt, p_a, rings = self._window(self._p_hist, t, p_cap, self._sigma_block)
        _, dps_dt, s_dps, _, _ = self._window(self._ps_hist, t, p_pump, self._sigma_block)
        full, v, s_v, _, _ = self._window(self._x_hist, t_x, x, self._sigma_x_block)
        return dpdt, s_dpdt, p_a, rings, dps_dt, s_dps, full, v, s_v


def _family_blocks(kind: str, seed: int, duration_s: float):
    m = draw(kind, seed, duration_s)
    bench = Bench(None, m.scenario, seed=m.seed, specs=m.specs)
    twin = Twin(bench.plant.params, TwinConfig())
    enc, blocks = FrameArrays(node=1), []
    for chunk in bench.chunks(duration_s, 10.0):
        cols, _ = can_array_columns(*enc.encode(chunk), [1])
        for c in cols:
            blocks += [o.block for o in twin.feed_arrays("node1", c.seq, c.t_s, c.values,
                                                          c.faulty, c.clock)]
    return bench.plant.params, twin.actuators["node1"].config.estimator, blocks


def _recording_blocks(name: str):
    twin = Twin(Params())
    blocks = []
    for _, c in ReplaySource(REC / name):
        blocks += [o.block for o in twin.feed_arrays(c.actuator, c.seq, c.t_s, c.values,
                                                     c.faulty, c.clock)]
    return twin.params, twin.actuators["node1"].config.estimator, blocks


# quantities that pass through zero: a relative tolerance means nothing there (a speed of
# 3e-9 m/s is the difference of flows of 1e-4 m3/s), so these are compared to an absolute one too.
# The compiled kernels sum in another order than BLAS (numpy and the reference alike): in the
# sensor faults' ill-conditioned stretch their speed differs by up to 7e-10 m/s, their position
# by up to 1e-12 m (tests/test_ekf_kernels.py); and eta_v's share of its sigma from the meter's
# cause, a difference of two variances, by 5e-16 of 3.9e-7 where the gain's variance has shrunk
_ABS = {"numpy": {"v_m_per_s": 1e-12},
        "numba": {**FLOORS, "eta_v_cause_sigma": 1e-12}}


@pytest.mark.parametrize("kernels", ["numpy", "numba"])
@pytest.mark.parametrize("source", ["family:seal-step:6:80", "family:meter-drift:17:125",
                                    "family:pump-wear:89:90", "sensor-faults.log.gz"])
def test_estimator_equals_plain_reference(source, kernels):
    if kernels == "numba":
        pytest.importorskip("numba", reason="the fast extra")
    if source.startswith("family:"):
        _, kind, seed, duration = source.split(":")
        params, cfg, blocks = _family_blocks(kind, int(seed), float(duration))
    else:
        params, cfg, blocks = _recording_blocks(source)
    fast, ref = E.Estimator(params, cfg, kernels=kernels), Reference(params, cfg, kernels="numpy")
    floors = _ABS[kernels]
    names = [f.name for f in dataclasses.fields(E.Estimate)]
    n = delivered = held = 0
    for b in blocks:
        e, r = fast.step(b), ref.step(b)
        assert (e is None) == (r is None)
        if e is None:
            continue
        bad = [k for k in names if not _close(getattr(e, k), getattr(r, k), k, floors)]
        assert not bad, (b.t_s, {k: (getattr(e, k), getattr(r, k)) for k in bad})
        n += 1
        delivered += e.delivery_informative
        held += e.informative_hold
    assert fast.rejects == ref.rejects
    np.testing.assert_allclose(fast.x, ref.x, rtol=1e-9, atol=1e-12)  # (v passes through 0)
    np.testing.assert_allclose(fast.P, ref.P, rtol=1e-9, atol=1e-300)
    assert (fast._Ph is None) == (ref._Ph is None)
    if fast._Ph is not None:
        np.testing.assert_allclose(fast._Ph, ref._Ph, rtol=1e-9, atol=1e-300)
    assert n > 3000 and held > 100  # the holds' continuity was exercised ...
    if "pump-wear:89" in source:  # ... the gain taken as known (nothing separates on 89) ...
        assert ref.consider_updates > 1000
    elif source.startswith("family:"):
        assert delivered > 100 and sum(ref.rejects.values()) > 0  # ... and Eq. (6)
    if "meter-drift" in source:  # ... a log step taken in stages (the covariance of its gain,
        # as the meter's step is handed to C_p), the meter's one-sided run (its step at 100 s), and
        # between lifts (the gain taken as known) the step released to the gain and C_p's
        # fast move handed to it
        assert ref.one_sided_reopens > 0 and ref.releases > 0 and ref.handed > 0 and ref.staged > 0


def test_estimate_is_the_dataclass_it_stands_for():
    """``_new_estimate`` gives what ``Estimate(**fields)`` gives: equal, same hash and repr,
    the fields in declaration order, still frozen."""
    params, cfg, blocks = _recording_blocks("seal-failure.log.gz")
    est = E.Estimator(params, cfg)
    last = None
    for b in blocks[:600]:
        last = est.step(b) or last
    made = E.Estimate(**vars(last))
    assert list(vars(last)) == [f.name for f in dataclasses.fields(E.Estimate)]
    assert last == made and hash(last) == hash(made) and repr(last) == repr(made)
    with pytest.raises(dataclasses.FrozenInstanceError):
        last.x_m = 0.0
    with pytest.raises(TypeError):
        E._new_estimate({"t_s": 0.0})


def test_consider_update_takes_the_gain_as_known_and_keeps_its_uncertainty_in_ph():
    """A consider update (the meter's gain where nothing separates it from the pump's leakage):
    the estimate and P take the gain as known (its column of H zeroed: the Joseph form with
    K = P H0' / S0, the gain's row of K zeroed, its value and variance kept), and ``_Ph``, the
    estimate's actual error covariance, is the Joseph form of the same K with the reading's
    true H, (I - K H) Ph (I - K H)' + K R K'. Where the gain is not yet correlated with anything,
    ``_Ph`` keeps C_p's variance wider than P's; the next separation makes ``_Ph`` the filter's P."""
    rng = np.random.default_rng(3)
    params = Params()
    for i in range(20):
        est = E.Estimator(params)
        A = rng.normal(size=(8, 8))
        est.P = A @ A.T + 0.1 * np.eye(8)
        if i % 2:  # the gain not yet correlated with anything, as before its first reading
            g = est.P[E.IG, E.IG]
            est.P[E.IG, :] = est.P[:, E.IG] = 0.0
            est.P[E.IG, E.IG] = g
        est.x = np.array([0.1, 0.0, 0.0, 500.0, -30.0, -26.0, 0.9, 1.0])
        H, R, y = rng.normal(size=8), float(rng.uniform(0.1, 2.0)), float(rng.normal())
        P0, x0 = est.P.copy(), est.x.copy()
        assert est._update("q_pump", y, H.copy(), R, (), math.inf, consider=E.IG)
        H0 = H.copy()
        H0[E.IG] = 0.0
        K = P0 @ H0 / (H0 @ P0 @ H0 + R)
        K[E.IG] = 0.0
        I0, It = np.eye(8) - np.outer(K, H0), np.eye(8) - np.outer(K, H)
        np.testing.assert_allclose(est.P, I0 @ P0 @ I0.T + np.outer(K, K) * R, rtol=1e-9,
                                   atol=1e-12)
        np.testing.assert_allclose(est._Ph, It @ P0 @ It.T + np.outer(K, K) * R, rtol=1e-9,
                                   atol=1e-12)
        np.testing.assert_allclose(est.x, x0 + K * y, rtol=1e-12, atol=1e-12)
        assert est.x[E.IG] == x0[E.IG] and est.P[E.IG, E.IG] == P0[E.IG, E.IG]
        assert est._Ph[E.IG, E.IG] == P0[E.IG, E.IG]
        if i % 2:  # the gain's uncertainty stays in the leakage's: taken as known, it would not
            assert est._Ph[E.ICP, E.ICP] > est.P[E.ICP, E.ICP]
        Ph = est._Ph.copy()
        est._separate()
        assert est._Ph is None and (est.P == Ph).all()


@pytest.mark.parametrize("consider", [None, E.IG])
def test_a_staged_log_step_keeps_the_covariance_of_the_gain_it_took(consider):
    """A reading that would move a log state by more than ``max_log_step`` is taken in stages:
    the step is f K y with f = max_log_step / |K y|_log, and P is the Joseph form of that gain,
    (I - f K H) P (I - f K H)' + f^2 K R K' (with a consider state: its row of K zeroed, its
    variance kept), not the optimal gain's: shrunk as for the whole step, P had the state a few
    sigma short of the reading with a narrow sigma, and the next readings were gated out."""
    rng = np.random.default_rng(5)
    params = Params()
    staged = 0
    for _ in range(20):
        est = E.Estimator(params)
        A = rng.normal(size=(8, 8))
        est.P = A @ A.T + 0.1 * np.eye(8)
        est.x = np.array([0.1, 0.0, 0.0, 500.0, -30.0, -26.0, 0.9, 1.0])
        H, R = rng.normal(size=8), float(rng.uniform(0.1, 2.0))
        y = float(rng.choice([-1.0, 1.0]) * rng.uniform(5.0, 20.0))  # a big innovation
        P0, x0 = est.P.copy(), est.x.copy()
        assert est._update("p_cyl", y, H.copy(), R, (), math.inf, consider=consider)
        H0 = H.copy()
        if consider is not None:
            H0[consider] = 0.0
        K = P0 @ H0 / (H0 @ P0 @ H0 + R)
        if consider is not None:
            K[consider] = 0.0
        big = max(abs(K[E.ICT] * y), abs(K[E.ICP] * y))
        f = min(1.0, est.cfg.max_log_step / big)
        staged += f < 1.0
        Kf = f * K
        I0 = np.eye(8) - np.outer(Kf, H0)
        np.testing.assert_allclose(est.P, I0 @ P0 @ I0.T + np.outer(Kf, Kf) * R, rtol=1e-9,
                                   atol=1e-12)
        np.testing.assert_allclose(est.x, x0 + Kf * y, rtol=1e-12, atol=1e-12)
    assert staged >= 10
