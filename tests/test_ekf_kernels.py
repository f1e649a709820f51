"""The compiled EKF kernels (``twin/ekf_numba.py``) against the numpy reference (``ekf_numpy``).

On random inputs kernel by kernel (random covariances, Jacobian rows, unit readings, consider
states, staged log steps, absent actual covariances, non-finite states), and whole: a fleet of
actuators that start, stop and go stale at different times, fed to two twins alike but for
their kernels, must give the same estimates (1e-9 relative, or 1 pm and 1 nm/s for the
piston's position and speed: summation order only), the same rejections and the same events.
"""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from benchmarks.compiled_kernels import within_ulps
from benchmarks.kernel_agreement import close as _close
from hydrotwin.adapters.runtime.replay_source import ReplaySource
from hydrotwin.twin import ekf_kernels, ekf_numpy
from hydrotwin.twin import estimator as E
from hydrotwin.twin.actuator import Twin, TwinConfig
from hydrotwin.twin.params import Params

nb = pytest.importorskip("hydrotwin.twin.ekf_numba", reason="the fast extra (numba)")

REC = Path(__file__).resolve().parents[1] / "recordings"
RTOL = 1e-12


def _spd(rng, scale):
    """A random covariance with variances spread over many decades, as the filter's are."""
    s = np.exp(rng.uniform(-12, 3, 8)) * scale
    A = rng.normal(size=(8, 8))
    C = A @ A.T + 8 * np.eye(8)
    d = np.sqrt(np.diag(C))
    return np.ascontiguousarray(C / np.outer(d, d) * np.outer(s, s))


def _case(rng):
    P = _spd(rng, 1.0)
    Ph = _spd(rng, 2.0) if rng.random() < 0.6 else None
    j = int(rng.integers(0, 8)) if rng.random() < 0.3 else -1
    H = rng.normal(size=8) * np.exp(rng.uniform(-6, 6, 8))
    consider = int(rng.integers(0, 8)) if j < 0 and rng.random() < 0.4 else -1
    R = float(np.exp(rng.uniform(-20, 2)))
    y = float(rng.normal() * np.exp(rng.uniform(-8, 4)))
    max_log_step = float(rng.choice([0.7, 1e-3, 1e-9]))  # the small ones stage the step
    return P, Ph, H, j, consider, R, y, max_log_step


def _update_scales(x, P, Ph, H, j, consider, R, y, S, pre):
    """The terms' scales of the updated x, P and Ph: |x| + |P| |H_c| |y / S|; by Cauchy-Schwarz
    sqrt(P_ii P_kk) for P - u u'; for (I - K H) Ph (I - K H)' + K R K' the same with each row
    of I - K H weighted by its magnitude."""
    Hd = np.eye(8)[j] if j >= 0 else H.copy()
    Hc = Hd.copy()
    if consider >= 0:
        Hc[consider] = 0.0
    sx = np.abs(x) + np.abs(P) @ np.abs(Hc) * abs(y / S)
    sd = np.sqrt(np.diag(P))
    sP = np.outer(sd, sd)
    if Ph is None:
        return sx, sP, None
    K = np.abs(np.asarray(pre)) / S
    if consider >= 0:
        K[consider] = 0.0
    sd = np.sqrt(np.diag(Ph))
    s = sd + K * (np.abs(Hd) @ sd)
    return sx, sP, np.outer(s, s) + np.outer(K, K) * R


@pytest.mark.parametrize("seed", range(4))
def test_innovation_and_update_agree_on_random_inputs(seed):
    rng = np.random.default_rng(seed)
    staged = considered = unit = honest = 0
    for _ in range(500):
        P, Ph, H, j, consider, R, y, mls = _case(rng)
        S0, nis0, pre = ekf_numpy.innovation(P, Ph, H, j, consider, R, y)
        S1, nis1, _ = nb.innovation(P.copy(), None if Ph is None else Ph.copy(), H, j, consider,
                                    R, y)
        assert S1 == pytest.approx(S0, rel=RTOL) and nis1 == pytest.approx(nis0, rel=RTOL)
        if not S0 > 0:
            continue
        x = rng.normal(size=8)
        args = (H, j, consider, y, R, mls)
        x0, P0, Ph0 = ekf_numpy.apply(x.copy(), P.copy(), None if Ph is None else Ph.copy(),
                                      *args, S0, None)
        x1, P1, Ph1 = nb.apply(x.copy(), P.copy(), None if Ph is None else Ph.copy(),
                               *args, S1, None)
        sx, sP, sPh = _update_scales(x, P, Ph, H, j, consider, R, y, S0, pre)
        assert within_ulps(x0, x1, sx) and within_ulps(P0, P1, sP)
        assert (Ph0 is None) == (Ph1 is None)
        if Ph0 is not None:
            assert within_ulps(Ph0, Ph1, sPh)
            honest += 1
        if consider >= 0:  # the consider state's value and variance are kept exactly
            assert x1[consider] == x[consider] and P1[consider, consider] == P[consider, consider]
            considered += 1
        staged += mls < 0.7 and max(abs(x0[E.ICT] - x[E.ICT]), abs(x0[E.ICP] - x[E.ICP])) \
            == pytest.approx(mls)
        unit += j >= 0
    assert staged > 20 and considered > 50 and unit > 50 and honest > 100


def test_update_reuses_innovation_products_as_it_recomputes_them():
    """``apply`` with the ``pre`` that ``innovation`` handed over equals ``apply`` that
    recomputes it (numpy), and the compiled one always recomputes."""
    rng = np.random.default_rng(7)
    for _ in range(200):
        P, Ph, H, j, consider, R, y, mls = _case(rng)
        S, _, pre = ekf_numpy.innovation(P, Ph, H, j, consider, R, y)
        if not S > 0:
            continue
        a = ekf_numpy.apply(np.zeros(8), P.copy(), Ph, H, j, consider, y, R, mls, S,
                            pre.copy() if j < 0 else P.copy()[:, j])
        b = ekf_numpy.apply(np.zeros(8), P.copy(), Ph, H, j, consider, y, R, mls, S, None)
        for u, v in zip(a, b):
            assert (u is None and v is None) or np.array_equal(u, v)


def _fused_against_two_calls(kernels, case, x, gate, far=math.inf, far_by_s=False) -> bool:
    """``update`` of ``case`` against ``innovation`` and, where it should apply, ``apply``: the
    same decision, S, NIS and x, P, Ph bits (asserted). Returns whether it applied."""
    P, Ph, H, j, consider, R, y, mls = case
    S, nis, _ = kernels.innovation(P.copy(), None if Ph is None else Ph.copy(), H, j, consider,
                                   R, y)
    ok = S > 0 and not nis > gate and not (y * y / S if far_by_s else nis) > far
    two = (x.copy(), P.copy(), None if Ph is None else Ph.copy())
    if ok:
        S2, _, pre2 = kernels.innovation(two[1], two[2], H, j, consider, R, y)
        two = kernels.apply(*two, H, j, consider, y, R, mls, S2, pre2)
    one = kernels.update(x.copy(), P.copy(), None if Ph is None else Ph.copy(), H, j, consider,
                         y, R, mls, gate, far, far_by_s)
    assert one[0] == ok
    assert np.array_equal([one[1], one[2]], [S, nis], equal_nan=True)
    for u, v in zip(one[3:], two):
        assert (u is None and v is None) or np.array_equal(u, v)
    return ok


@pytest.mark.parametrize("kernels", [ekf_numpy, nb], ids=["numpy", "numba"])
def test_the_fused_update_is_innovation_then_apply_bit_for_bit(kernels):
    """``update`` (one call) gives exactly what ``innovation`` and, unless gated, ``apply`` give
    in two, in either implementation: the same S, NIS, decision and x, P, Ph bits, with gates
    at, below and above the NIS and an infinite one."""
    rng = np.random.default_rng(11)
    applied = gated = 0
    for _ in range(600):
        case = _case(rng)
        P, Ph, H, j, consider, R, y, _ = case
        S, nis, _ = kernels.innovation(P, Ph, H, j, consider, R, y)
        gate = float(rng.choice([math.inf, 9.0, 1.0, 0.01, nis if math.isfinite(nis) else 1.0]))
        ok = _fused_against_two_calls(kernels, case, rng.normal(size=8), gate)
        applied += ok
        gated += S > 0 and not ok
    assert applied > 200 and gated > 50


@pytest.mark.parametrize("kernels", [ekf_numpy, nb], ids=["numpy", "numba"])
def test_the_fused_update_leaves_a_far_reading_to_its_caller(kernels):
    """With ``far`` (the one-sided meter's test of a run), ``update`` applies a reading only
    below the gate and not far (its NIS, or with ``far_by_s`` y^2 / S, at most ``far``), and
    then exactly as ``innovation`` and ``apply`` do; a reading it leaves is left untouched (x,
    P and Ph bit for bit), with the S and NIS its caller judges it by."""
    rng = np.random.default_rng(12)
    applied = far_left = 0
    for _ in range(600):
        case = _case(rng)
        P, Ph, H, j, consider, R, y, _ = case
        S, nis, _ = kernels.innovation(P, Ph, H, j, consider, R, y)
        by_s = bool(rng.random() < 0.5)
        judged = y * y / S if by_s else nis
        at = judged if math.isfinite(judged) else 1.0
        far = float(rng.choice([math.inf, 1.0, 0.05, at, 0.5 * at]))  # (at: not far)
        gate = float(rng.choice([math.inf, 9.0]))
        ok = _fused_against_two_calls(kernels, case, rng.normal(size=8), gate, far, by_s)
        applied += ok
        far_left += S > 0 and not nis > gate and judged > far
    assert applied > 150 and far_left > 100


def test_the_windows_agree_bit_for_bit_and_fit_the_line():
    """The dp/dt windows in either implementation: the same pushes (dropouts empty them), the
    same full/not-full answers and the same fits to the last bit (the same sums in the same
    order); a window on a line gives its slope and mean, and one that rings says so."""
    rng = np.random.default_rng(5)
    for n in (4, 10, 25):
        w0 = (np.zeros(n), np.zeros(n), np.zeros(1, np.int64))
        w1 = (np.zeros(n), np.zeros(n), np.zeros(1, np.int64))
        full = fits = 0
        t = 1.8e9  # an epoch clock's block times
        for _ in range(400):
            t += 0.02 * rng.uniform(0.5, 1.5)
            p = float(rng.normal(1e7, 1e5)) if rng.random() > 0.03 else math.nan
            s0, ratio = float(rng.choice([1e3, 1e5, 1e7])), 4.0
            a = ekf_numpy.window_push_fit(*w0, t, p, s0, ratio)
            b = nb.window_push_fit(*w1, t, p, s0, ratio)
            assert np.array_equal(a, b, equal_nan=True) and type(a[3]) is type(b[3]) is bool
            assert all(np.array_equal(u, v) for u, v in zip(w0, w1))
            assert ekf_numpy.window_push(*[c.copy() for c in w0], t, math.inf) is False
            if w0[2][0] == n:
                full += 1
                fa = ekf_numpy.window_fit(w0[0], w0[1], s0, ratio)
                assert np.array_equal(fa, nb.window_fit(w1[0], w1[1], s0, ratio)) and fa == a
                fits += 1
        assert full > 100 and fits == full
    for k in (ekf_numpy, nb):
        w = (np.zeros(10), np.zeros(10), np.zeros(1, np.int64))
        for i in range(12):
            out = k.window_push_fit(*w, 0.02 * i, 5e6 + 2e6 * 0.02 * i, 1e3, 4.0)
        slope, se, mean, rings = out
        assert slope == pytest.approx(2e6, rel=1e-9) and mean == pytest.approx(5e6 + 2e6 * 0.13)
        assert se == pytest.approx(1e3 / math.sqrt(np.sum((np.arange(2, 12) * 0.02 - 0.13) ** 2)))
        assert not rings
        ring = k.window_fit(w[0], w[1] + np.where(np.arange(10) % 2, 1e5, -1e5), 1e3, 4.0)
        assert ring[3] and ring[1] > 100 * se


def test_a_blocks_three_windows_in_one_call_are_the_calls_one_by_one():
    """``block_windows`` (the cap's and the pump line's dp/dt, the positions' speed, pushed and
    fitted in one call) gives, in either implementation, what ``window_push_fit`` on the two
    pressure windows and ``window_push`` and ``window_fit`` on the positions' give one by one:
    the same numbers and windows to the last bit, through dropouts of each reading apart."""
    rng = np.random.default_rng(6)
    n = 10

    def windows():
        return [(np.zeros(n), np.zeros(n), np.zeros(1, np.int64)) for _ in range(3)]

    ref, w_np, w_nb = windows(), windows(), windows()
    t, full = 1.8e9, 0
    for i in range(600):
        t += 0.02
        p_cap, p_pump, x = (float(rng.normal(1e7, 1e5)), float(rng.normal(1.2e7, 1e5)),
                            0.3 + 0.05 * math.sin(i / 9) + float(rng.normal(0, 1e-5)))
        p_cap, p_pump, x = (v if rng.random() > 0.03 else math.nan for v in (p_cap, p_pump, x))
        t_x = t + float(rng.choice([0.0, 1e-3]))
        s0_p, s0_x = float(rng.choice([1e3, 1e5])), 2e-6
        a = ekf_numpy.window_push_fit(*ref[0], t, p_cap, s0_p, 4.0)
        b = ekf_numpy.window_push_fit(*ref[1], t, p_pump, s0_p, 4.0)
        f = ekf_numpy.window_push(*ref[2], t_x, x)
        v = ekf_numpy.window_fit(ref[2][0], ref[2][1], s0_x, 4.0)[:2] if f else (math.nan,) * 2
        want = (*a, *b[:2], f, *v)
        for k, w in ((ekf_numpy, w_np), (nb, w_nb)):
            got = k.block_windows(*w, t, p_cap, p_pump, t_x, x, s0_p, s0_x, 4.0)
            assert np.array_equal(got, want, equal_nan=True)
            assert type(got[3]) is type(got[6]) is bool
            assert all(np.array_equal(u, r) for ws, rs in zip(w, ref) for u, r in zip(ws, rs))
        full += f and math.isfinite(a[0]) and math.isfinite(b[0])
    assert full > 150


@pytest.mark.parametrize("seed", range(3))
def test_predict_and_sanitise_agree_on_random_inputs(seed):
    rng = np.random.default_rng(100 + seed)
    for _ in range(300):
        P = _spd(rng, 1.0)
        Ph = _spd(rng, 1.0) if rng.random() < 0.5 else None
        dt = float(rng.uniform(1e-3, 0.5))
        F = np.eye(8)
        F[E.IX, E.IV], F[E.IX, E.IA], F[E.IV, E.IA] = dt, 0.5 * dt * dt, dt
        q = np.diag(np.exp(rng.uniform(-20, 0, 8)))
        x = rng.normal(size=8)
        r0 = ekf_numpy.predict(x.copy(), P.copy(), None if Ph is None else Ph.copy(), F, F.T, q)
        r1 = nb.predict(x.copy(), P.copy(), None if Ph is None else Ph.copy(), F, F.T, q)
        # the terms' scales: |F| |x|, and |F| sqrt(diag) outer itself, plus Q
        assert within_ulps(r0[0], r1[0], np.abs(F) @ np.abs(x))
        for a, b, C in ((r0[1], r1[1], P), (r0[2], r1[2], Ph)):
            assert (a is None) == (b is None)
            if a is not None:
                s = np.abs(F) @ np.sqrt(np.diag(C))
                assert within_ulps(a, b, np.outer(s, s) + q)
        # sanitise: a clamp, a non-positive variance, a non-finite element somewhere
        x = rng.normal(size=8) * 100
        P2 = P.copy()
        P2[3, 3] = -abs(P2[3, 3]) * 10.0 ** rng.uniform(-3, 9) if rng.random() < 0.5 else 0.0
        bad = rng.random() < 0.3
        if bad:
            (P2 if Ph is None or rng.random() < 0.5 else Ph)[int(rng.integers(8)), 2] = \
                rng.choice([np.inf, -np.inf, np.nan])
        lo, hi = E.X_LO.copy(), E.X_HI.copy()
        a = (x.copy(), P2.copy(), None if Ph is None else Ph.copy())
        b = (x.copy(), P2.copy(), None if Ph is None else Ph.copy())
        ok0, Pa, Pha = ekf_numpy.sanitise(*a, lo, hi)
        ok1, Pb, Phb = nb.sanitise(*b, lo, hi)
        assert ok0 == ok1 == (not bad)
        assert np.array_equal(a[0], b[0])  # the clamp is exact
        if ok0:
            # set to 1e-12 whatever its size (raised by adding 1e-12 - d, a variance below
            # about -1e4 became exactly 0); the rest of P as it was
            assert np.array_equal(Pa, Pb) and Pa[3, 3] == 1e-12
            want = P2.copy()
            k = np.flatnonzero(np.diag(P2) <= 0)
            want[k, k] = 1e-12
            assert np.array_equal(Pa, want)
            assert (Pha is None and Phb is None) or np.array_equal(Pha, Phb)


def test_sanitise_clamps_and_keeps_nan_as_the_restart_signal():
    x = np.array([0.1, 0.0, 0.0, -5.0, 0.0, -99.0, 2.0, math.nan])
    for k in (ekf_numpy, nb):
        xx = x.copy()
        ok, _, _ = k.sanitise(xx, np.eye(8), None, E.X_LO, E.X_HI)
        assert not ok and math.isnan(xx[7])
        assert xx[3] == 0.0 and xx[5] == E.X_LO[5] and xx[6] == E.X_HI[6]


# -- whole twins: a fleet whose actuators start, stop and go stale at different times ----------

_FIELDS = [f.name for f in dataclasses.fields(E.Estimate)]


# The piston's position and speed pass through zero (its speed is a difference of flows of
# 1e-4 m3/s, its position near the bottom stop micrometres): there a relative tolerance means
# nothing, and they are compared to 1 pm and 1 nm/s as well (``kernel_agreement.close``, whose
# floors are these). Measured on this fleet: the speed's largest difference 6.8e-10 m/s and the
# position's 8.3e-13 m, both in the sensor faults' stretch at 79-86 s, where the position sensor
# fails and the filter's updates are ill-conditioned (elsewhere 1.1e-14 m/s and 3.3e-16 m);
# every other estimate within 1e-9.


@pytest.fixture(scope="module")
def recorded():
    """The shipped recordings' sample columns, chunk by chunk."""
    out = {}
    for name in ("nominal", "seal-failure", "pump-wear", "sensor-faults", "cooler-failure"):
        out[name] = [c for _, c in ReplaySource(REC / f"{name}.log.gz")]
    return out


def _schedule(recorded):
    """(round, actuator, chunk) in feeding order, and the live clock of each round: five
    actuators of five recordings; one starts 20 rounds late, one stops at a third of its
    recording, one goes silent for 30 rounds (its data resumes with a gap: stale raised and
    cleared) and one stops half-way while the clock runs on (stale ticks to the end)."""
    plan = {"a-nominal": ("nominal", 0, None, ()),
            "b-seal": ("seal-failure", 20, None, ()),
            "c-wear": ("pump-wear", 0, 1 / 3, ()),
            "d-faults": ("sensor-faults", 5, None, range(40, 70)),
            "e-cooler": ("cooler-failure", 0, 0.5, ())}
    feeds = []
    for act, (rec, start, stop, silent) in plan.items():
        chunks = recorded[rec]
        n = len(chunks) if stop is None else int(len(chunks) * stop)
        for i, c in enumerate(chunks[:n]):
            if i not in silent:
                feeds.append((start + i, act, c))
    feeds.sort(key=lambda f: (f[0], f[1]))
    return feeds


def _run_fleet(feeds, kernels):
    twin = Twin(Params(), TwinConfig(kernels=kernels))
    outs = []
    last_round = None
    for rnd, act, c in feeds:
        if rnd != last_round:
            outs += twin.tick(rnd * 1.0)  # a live clock: 1 s a round, as a service's
            last_round = rnd
        outs += twin.feed_arrays(act, c.seq, c.t_s, c.values, c.faulty, c.clock)
    for extra in range(1, 5):
        outs += twin.tick((last_round + extra) * 1.0)
    outs += twin.flush()
    return twin, outs


def test_a_fleet_gives_the_same_estimates_and_events_with_either_kernels(recorded):
    feeds = _schedule(recorded)
    ref_twin, ref = _run_fleet(feeds, "numpy")
    fast_twin, fast = _run_fleet(feeds, "numba")
    assert {a.estimator.kernels for a in ref_twin.actuators.values()} == {"numpy"}
    assert {a.estimator.kernels for a in fast_twin.actuators.values()} == {"numba"}
    assert len(ref) == len(fast) > 10000
    kinds = set()
    for r, f in zip(ref, fast):
        assert (r.actuator, r.block.t_s, r.block.received, r.flags) == \
            (f.actuator, f.block.t_s, f.block.received, f.flags)
        assert (r.estimate is None) == (f.estimate is None)
        if r.estimate is not None:
            bad = [k for k in _FIELDS if not _close(getattr(r.estimate, k), getattr(f.estimate, k), k)]
            assert not bad, (r.actuator, r.block.t_s,
                             {k: (getattr(r.estimate, k), getattr(f.estimate, k)) for k in bad})
        assert len(r.events) == len(f.events)
        for er, ef in zip(r.events, f.events):
            assert (er.t, er.actuator, er.kind, er.state, er.severity, er.message) == \
                (ef.t, ef.actuator, ef.kind, ef.state, ef.severity, ef.message)
            assert _close(er.value, ef.value) and _close(er.expected, ef.expected)
            kinds.add((er.actuator, er.kind, er.state))
    for name, a in ref_twin.actuators.items():
        assert a.estimator.rejects == fast_twin.actuators[name].estimator.rejects
    assert ref_twin.summary().keys() == fast_twin.summary().keys()
    # the schedule did what it says: a late start, a gap inside the data, a live silence
    assert ("d-faults", "stale", "raised") in kinds and ("d-faults", "stale", "cleared") in kinds
    assert ("e-cooler", "stale", "raised") in kinds
    assert sum(r.block.received == 0 for r in ref) > 10  # stale ticks, the estimate held
    assert any(k[0] == "b-seal" and k[1] != "stale" for k in kinds)  # the seal's alarm


def test_replay_gives_the_same_events_and_summary_with_either_kernels(tmp_path):
    """The CLI's ``--kernels`` and the config's ``[twin] kernels``: a shipped recording with a
    seal failure, replayed with each, writes the same events and summary (but its wall time)."""
    import json

    cfg = tmp_path / "numpy.toml"
    cfg.write_text('[twin]\nkernels = "numpy"\n')
    runs = {"numba": ["--kernels", "numba"], "numpy": ["--config", str(cfg)]}
    out = {}
    for name, extra in runs.items():
        ev, sm = tmp_path / f"{name}.jsonl", tmp_path / f"{name}.json"
        r = subprocess.run([sys.executable, "-m", "hydrotwin", "replay",
                            str(REC / "seal-failure.log.gz"), "--fast", "--quiet",
                            "--events", str(ev), "--summary", str(sm), *extra],
                           capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr
        doc = json.loads(sm.read_text())
        doc.pop("wall_s")
        out[name] = (ev.read_bytes(), doc)
    assert out["numba"] == out["numpy"]
    assert b'"kind":"leakage"' in out["numpy"][0] and b'"severity":"alarm"' in out["numpy"][0]


def test_an_archive_job_carries_its_kernels_to_the_worker(tmp_path):
    """``hydrotwin replay A B --kernels K``: each job replays with K (a job of numpy's and one of
    numba's write the same events), and kernels that do not exist fail the run once, up front."""
    from hydrotwin.adapters.runtime import archive as ar

    rec = [REC / "seal-failure.log.gz"]
    events = {}
    for k in ("numpy", "numba"):
        (job,) = ar.make_jobs(rec, tmp_path / k, kernels=k)
        assert job.kernels == k
        (tmp_path / k).mkdir()
        entry = ar.run_job(job)
        assert entry["status"] == "ok", entry
        events[k] = Path(job.events).read_bytes()
    assert events["numpy"] == events["numba"] and b'"kind":"leakage"' in events["numpy"]
    r = subprocess.run([sys.executable, "-m", "hydrotwin", "replay", str(rec[0]),
                        str(REC / "nominal.log.gz"),
                        "--out", str(tmp_path / "x"), "--kernels", "numba", "--quiet"],
                       capture_output=True, text=True, timeout=300,
                       env={"PYTHONPATH": str(_no_numba(tmp_path)), "PATH": "/usr/bin:/bin"})
    assert r.returncode == 2 and "--kernels" in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert not (tmp_path / "x").exists()  # refused before any output


def test_a_workers_warm_up_loads_the_kernels_its_jobs_use(tmp_path):
    """The LocalCluster's warm-up loads the jobs' kernels in every worker before the first job
    (in a fresh process: numba's import is what it moves out of the jobs); a config or choice
    that cannot load is left for the jobs to report."""
    code = ("import sys\n"
            "from hydrotwin.adapters.runtime.archive import warm_up\n"
            "warm_up(None, 'numba')\n"
            "print('numba' in sys.modules, 'hydrotwin.twin.ekf_numba' in sys.modules)\n"
            f"warm_up({str(tmp_path / 'missing.toml')!r}, None)\n"
            "warm_up(None, 'fortran')\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.split() == ["True", "True"], r.stderr
    r = subprocess.run([sys.executable, "-c", "import sys\n"
                        "from hydrotwin.adapters.runtime.archive import warm_up\n"
                        "warm_up(None, 'numpy')\nprint('numba' in sys.modules)\n"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "False", r.stderr


def test_loading_the_compiled_kernels_leaves_scipy_linalg_unloaded_and_importable():
    """In a fresh process, numba's BLAS probe at its target's set-up finds no ``scipy.linalg``
    while the kernels load (0.2 s of a replay's start-up). Afterwards ``scipy.linalg`` imports,
    and numba code calling ``np.dot`` still compiles with its BLAS and gives the right answer.
    Where ``scipy.linalg`` is loaded first, it is left as it is."""
    code = ("import sys\n"
            "from hydrotwin.twin import ekf_kernels\n"
            "print(ekf_kernels.name_of(ekf_kernels.load('auto')))\n"
            "ekf_kernels.load('numba'); ekf_kernels.load_blocks('numba')\n"
            "print('scipy.linalg' in sys.modules, 'numba.np.arraymath' in sys.modules)\n"
            "import numpy as np, numba, scipy.linalg\n"
            "f = numba.njit(lambda a, b: np.dot(a, b))\n"
            "a = np.arange(12.0).reshape(3, 4)\n"
            "print(np.array_equal(f(a, a.T), a @ a.T), float(scipy.linalg.det(np.eye(3) * 2)))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["numba", "False", "True", "True", "8.0"], r.stdout
    first = ("import sys, scipy.linalg\nlinalg = scipy.linalg\n"
             "from hydrotwin.twin import ekf_kernels\nekf_kernels.load('numba')\n"
             "print(sys.modules['scipy.linalg'] is linalg)\n")
    r = subprocess.run([sys.executable, "-c", first], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "True", r.stderr


def _no_numba(tmp_path: Path) -> Path:
    """A directory whose ``numba`` package raises ImportError: first on a child's path, an
    install without the fast extra."""
    d = tmp_path / "no-numba"
    (d / "numba").mkdir(parents=True, exist_ok=True)
    (d / "numba" / "__init__.py").write_text("raise ImportError('No module named numba')\n")
    return d


def test_the_compiled_kernels_round_alike_on_every_cpu(tmp_path):
    """The machine code numba makes here for the kernels has no fused multiply-add and no
    packed (SIMD) arithmetic: every sum is taken term by term in the loops' order, so it rounds
    the same on a CPU with FMA as on one without. (Compiled afresh into an empty cache: numba
    shows no machine code for cached kernels.)"""
    code = ("from hydrotwin.twin import ekf_numba as k\n"
            "import re\n"
            "for f in (k._predict, k._innovation, k._apply, k._update, k._sanitise,\n"
            "          k.window_fit, k._block_windows):\n"
            "    asm = ''.join(f.inspect_asm().values())\n"
            "    fused = len(re.findall(r'\\bv?f(n)?m(add|sub)\\w*', asm))\n"
            "    packed = len(re.findall(r'\\bv?(add|sub|mul|div)pd\\b', asm))\n"
            "    scalar = len(re.findall(r'\\bv?(add|mul)sd\\b', asm))\n"
            "    print(f.__name__, fused, packed, scalar)\n")
    import os
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    rows = [line.split() for line in r.stdout.strip().splitlines()]
    assert len(rows) == 7
    for name, fused, packed, scalar in rows:
        assert int(fused) == 0 and int(packed) == 0, (name, fused, packed)
        if name != "_sanitise":  # (it only compares, clamps and sets)
            assert int(scalar) > 10, name  # the arithmetic is there, as scalar instructions


def test_auto_picks_numba_where_installed_and_the_table_names_it():
    assert ekf_kernels.load("auto") is nb
    assert ekf_kernels.name_of(ekf_kernels.load("numpy")) == "numpy"
    assert E.Estimator(Params(), kernels="numpy").kernels == "numpy"
    with pytest.raises(ekf_kernels.KernelsUnavailable, match="unknown EKF kernels 'fortran'"):
        ekf_kernels.load("fortran")


def test_numba_absent_auto_falls_back_and_asking_for_it_is_one_line(tmp_path):
    """An install without the fast extra: a numba that does not import (made real for the
    child process by a package of that name that raises ImportError, first on its path)."""
    code = ("from hydrotwin.twin import ekf_kernels as k\n"
            "print(k.name_of(k.load('auto')))\n")
    env_path = str(_no_numba(tmp_path))
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       env={"PYTHONPATH": env_path, "PATH": "/usr/bin:/bin"}, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "numpy", r.stderr
    r = subprocess.run([sys.executable, "-m", "hydrotwin", "replay", str(REC / "nominal.log.gz"),
                        "--fast", "--quiet", "--kernels", "numba"], capture_output=True, text=True,
                       env={"PYTHONPATH": env_path, "PATH": "/usr/bin:/bin"}, timeout=120)
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "--kernels" in lines[0] and "hydrotwin[fast]" in lines[0], r.stderr
    assert "Traceback" not in r.stderr
    # a command that builds its twin from the config alone (whatif): the config's choice, the
    # same one line
    cfg = tmp_path / "numba.toml"
    cfg.write_text('[twin]\nkernels = "numba"\n')
    r = subprocess.run([sys.executable, "-m", "hydrotwin", "whatif", str(REC / "nominal.log.gz"),
                        "--config", str(cfg)], capture_output=True, text=True,
                       env={"PYTHONPATH": env_path, "PATH": "/usr/bin:/bin"}, timeout=120)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and "'numba' unavailable" in lines[0], r.stderr
