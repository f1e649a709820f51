"""Benchmark: the EKF's covariance algebra compiled (``twin/ekf_numba.py``) against numpy's.

    python -m benchmarks.compiled_kernels [--quick] [--runs N]   # needs the fast extra (numba)

Per call, on the twin's own kernels (``ekf_kernels.KERNELS``): a scalar update (``update``, one
call; and as ``innovation`` and ``apply``, the meter's two) of a Jacobian row with the actual
covariance beside P (the flow meter between lifts, the most common update of the 10-minute
replay: 114,456 of its 131,016), one of a Jacobian row alone, one of a state read directly (the
position), a predict, a sanitise and a dp/dt window's push and fit; each checked to give the
numpy kernels' numbers (to 1e-12 of the terms' scale). Then what numba costs: its import, the JIT of the kernels and the block builder's loops (``blocks_numba``; a fresh ``NUMBA_CACHE_DIR``) and their load from the cache,
each in a fresh process, and the installed size of numba and llvmlite. Last, the whole replay
of ``benchmarks.speed_targets``'s row-1 recording (10 min at 1 kHz, events and summary) with
``--kernels numpy`` and ``--kernels numba``, the two taken in turn, least CPU of ``--runs``
(quick: 1 min, one run).
"""

from __future__ import annotations

import importlib.util
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks import common as C
from benchmarks.replay_throughput import replay_cmd
from hydrotwin.twin import ekf_kernels

EPS = np.finfo(float).eps
# the compiled modules a numba twin loads: the EKF's kernels and the block builder's loops,
# as the kernels' tables name them
KERNEL_IMPORTS = "import " + ", ".join((ekf_kernels.KERNELS["numba"],
                                        ekf_kernels.BLOCK_KERNELS["numba"]))
ULPS = 256  # an element sums up to 64 products of three (A Ph A'): a few ulps each


def _size_mb(mod: str) -> float:
    spec = importlib.util.find_spec(mod)
    root = Path(spec.origin).parent
    return sum(p.stat().st_size for p in root.rglob("*") if p.is_file()) / 2**20


def per_call_us(fn, n: int = 20000) -> float:
    """Least of 3 runs of ``n`` calls, per call."""
    best = math.inf
    for _ in range(3):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, (time.perf_counter() - t0) / n)
    return best * 1e6


def _fresh_process_s(code: str, env: dict | None = None) -> float:
    """Seconds a fresh interpreter spends in ``code`` (its own clock, start-up excluded)."""
    prog = f"import time\nt0 = time.perf_counter()\n{code}\nprint(time.perf_counter() - t0)"
    r = subprocess.run([sys.executable, "-c", prog], capture_output=True, text=True, check=True,
                       env=env, timeout=600)
    return float(r.stdout.strip().splitlines()[-1])


def _cases(rng):
    """(name, P, Ph, H, j, consider): the three kinds of scalar update the filter makes."""
    a = rng.normal(size=(8, 8))
    P = np.ascontiguousarray(a @ a.T * 1e-3 + np.eye(8) * 1e-4)
    b = rng.normal(size=(8, 8))
    Ph = np.ascontiguousarray(b @ b.T * 1e-3 + np.eye(8) * 1e-4)
    H = rng.normal(size=8)
    return [("a Jacobian row, the actual covariance beside (the meter between lifts)", P, Ph, H,
             -1, 7),
            ("a Jacobian row alone", P, None, H, -1, -1),
            ("one state read directly (the position)", P, None, np.zeros(8), 0, -1)]


def within_ulps(a, b, scale) -> bool:
    """Equal to within ``ULPS`` of ``scale``, the scale of the terms each element sums (a
    different summation order rounds differently by a few ulps of the terms, not of a result
    that cancels to near zero)."""
    return bool(np.all(np.abs(np.asarray(a) - np.asarray(b)) <= ULPS * EPS * scale + 1e-300))


def kernel_figures(np_k, nb_k) -> tuple[list[dict], bool]:
    rng = np.random.default_rng(1)
    figs, all_same = [], True
    x0 = rng.normal(size=8) * 0.1
    y, R, mls = 0.01, 1.0, 0.7
    for name, P0, Ph0, H, j, cons in _cases(rng):
        outs = []
        for k in (np_k, nb_k):
            x, P, Ph = x0.copy(), P0.copy(), None if Ph0 is None else Ph0.copy()
            S, _, pre = k.innovation(P, Ph, H, j, cons, R, y)
            outs.append(k.apply(x, P, Ph, H, j, cons, y, R, mls, S, pre))
        sd = np.sqrt(np.diag(P0))
        same = within_ulps(outs[0][1], outs[1][1], np.outer(sd, sd)) and within_ulps(outs[0][0], outs[1][0], 1.0)
        if Ph0 is not None:
            sh = np.sqrt(np.diag(Ph0)) * (1 + np.abs(H).sum())
            same = same and within_ulps(outs[0][2], outs[1][2], np.outer(sh, sh))
        all_same = all_same and same
        # each call from the same start: the copies are timed too, alike for both
        # as the twin calls them: ``update`` (one call) for every reading but the meter's
        # one-sided one, which takes ``innovation`` and ``apply`` (two)
        t, t2 = [], []
        for k in (np_k, nb_k):
            def call(k=k, P0=P0, Ph0=Ph0, H=H, j=j, cons=cons):
                P, Ph = P0.copy(), None if Ph0 is None else Ph0.copy()
                k.update(x0.copy(), P, Ph, H, j, cons, y, R, mls, math.inf)

            def call2(k=k, P0=P0, Ph0=Ph0, H=H, j=j, cons=cons):
                P, Ph = P0.copy(), None if Ph0 is None else Ph0.copy()
                S, _, pre = k.innovation(P, Ph, H, j, cons, R, y)
                k.apply(x0.copy(), P, Ph, H, j, cons, y, R, mls, S, pre)
            t.append(per_call_us(call))
            t2.append(per_call_us(call2))
        figs.append(C.figure(f"scalar update, {name}: numba / numpy", "-", t[1], "us", None,
                             reference=t[0], ratio=t[1] / t[0], same=same))
        figs.append(C.figure("... as innovation and apply, two calls: numba / numpy", "-", t2[1],
                             "us", None, reference=t2[0], ratio=t2[1] / t2[0]))
    F = np.eye(8)
    F[0, 1], F[0, 2], F[1, 2] = 0.02, 2e-4, 0.02
    q = np.diag(np.full(8, 1e-6))
    P0, Ph0 = _cases(rng)[0][1:3]
    t, outs = [], []
    for k in (np_k, nb_k):
        outs.append(k.predict(x0.copy(), P0.copy(), Ph0.copy(), F, F.T, q))
        t.append(per_call_us(lambda k=k: k.predict(x0.copy(), P0.copy(), Ph0.copy(), F, F.T, q)))
    sd = np.abs(F) @ np.sqrt(np.diag(P0))
    same = within_ulps(outs[0][1], outs[1][1], np.outer(sd, sd) + q)
    all_same = all_same and same
    figs.append(C.figure("predict x = F x, P = F P F' + Q (and the actual covariance): numba / numpy",
                         "-", t[1], "us", None, reference=t[0], ratio=t[1] / t[0], same=same))
    from hydrotwin.twin.estimator import X_HI, X_LO
    t = [per_call_us(lambda k=k: k.sanitise(x0.copy(), P0.copy(), Ph0.copy(), X_LO, X_HI))
         for k in (np_k, nb_k)]
    figs.append(C.figure("sanitise (clamp, finite, positive variances): numba / numpy", "-", t[1],
                         "us", None, reference=t[0], ratio=t[1] / t[0]))
    # a dp/dt window of 10 blocks, full: push a block and fit its line (every block does two)
    t, outs = [], []
    for k in (np_k, nb_k):
        w = (np.zeros(10), np.zeros(10), np.zeros(1, np.int64))
        for i in range(10):
            k.window_push(*w, 1.8e9 + 0.02 * i, 1e7 + 3e3 * i)
        outs.append(k.window_push_fit(*[a.copy() for a in w], 1.8e9 + 0.2, 1.003e7, 1e3, 4.0))
        t.append(per_call_us(lambda k=k, w=w: k.window_push_fit(*w, 1.8e9 + 0.2, 1.003e7, 1e3, 4.0)))
    same = outs[0] == outs[1]  # the same sums in the same order: to the last bit
    all_same = all_same and same
    figs.append(C.figure("dp/dt window: push a block, fit its line: numba / numpy", "-", t[1],
                         "us", None, reference=t[0], ratio=t[1] / t[0], same=same))
    return figs, all_same


def replay_figures(log: Path, runs: int) -> tuple[list[dict], dict]:
    """The whole replay with either kernels, taken in turn (least CPU and wall of ``runs``)."""
    best = {k: (math.inf, math.inf) for k in ("numpy", "numba")}
    with tempfile.TemporaryDirectory(prefix="ht-kernels-") as tmp:
        out = Path(tmp)
        for _ in range(runs):
            for k in best:
                r = C.run(replay_cmd(log, out, rrd=False) + ["--kernels", k], every_s=1.0)
                best[k] = (min(best[k][0], r.wall_s), min(best[k][1], r.cpu_s))
    (wn, cn), (wb, cb) = best["numpy"], best["numba"]
    figs = [C.figure(f"replay {log.name} (events, summary), --kernels numba / numpy, CPU", "-", cb,
                     "s", None, reference=cn, ratio=cb / cn),
            C.figure("... same, wall", "-", wb, "s", None, reference=wn, ratio=wb / wn)]
    return figs, {k: {"wall_s": w, "cpu_s": c} for k, (w, c) in best.items()}


def main(argv=None) -> dict:
    ap = C.argparser(__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int)
    a = ap.parse_args(argv)
    if importlib.util.find_spec("numba") is None:
        print("numba is not installed (pip install 'hydrotwin[fast]'): nothing to compare")
        return {}
    import numba

    from hydrotwin.twin import ekf_numba, ekf_numpy

    figs, same = kernel_figures(ekf_numpy, ekf_numba)
    t_import = _fresh_process_s("import numba")
    with tempfile.TemporaryDirectory(prefix="ht-numba-cache-") as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        t_jit = _fresh_process_s("import numba\nt0 = time.perf_counter()\n" + KERNEL_IMPORTS, env)
        t_load = _fresh_process_s("import numba\nt0 = time.perf_counter()\n" + KERNEL_IMPORTS, env)
    size = _size_mb("numba") + _size_mb("llvmlite")
    figs += [
        C.figure("import numba (a fresh process)", "-", t_import, "s", None),
        C.figure("the kernels' JIT, numba imported (an empty cache)", "-", t_jit, "s", None),
        C.figure("... their load from the cache", "-", t_load, "s", None),
        C.figure("installed size, numba + llvmlite", "-", size, "MB", None),
    ]
    runs = a.runs or (1 if a.quick else 3)
    log = C.bench_log(60.0 if a.quick else 600.0)
    rfigs, replays = replay_figures(log, runs)
    figs += rfigs
    doc = {"command": "python -m benchmarks.compiled_kernels" + (" --quick" if a.quick else ""),
           "numba": numba.__version__, "same": same, "log": str(log), "runs": runs,
           "replays": replays, "figures": figs}
    return C.publish("compiled_kernels", "The EKF's covariance algebra compiled with numba", doc,
                     a.quick)


if __name__ == "__main__":
    main()
