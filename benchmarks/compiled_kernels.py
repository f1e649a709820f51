"""Benchmark: would compiling the EKF's linear algebra with numba pay for its weight?

    python -m benchmarks.compiled_kernels      # needs numba (not a dependency: pip install numba)

Times the estimator's own scalar update (``Estimator._update`` with a Jacobian row) and predict
(``Estimator._predict``) on an 8-state filter, against numba kernels of the same math (loops,
``cache=True``), checks that both give the same x and P (to 1e-12 relative), and prints numba's
import time, its first call (the JIT, or the cache's load when run again) and the installed size
of numba and llvmlite. A block takes about 4.4 scalar updates and one predict (the replay
profile's call counts), so the kernels' saving per block is set beside the whole replay's cost
per block (``benchmarks.speed_targets`` row T1: about 150 us a block of 20 samples).
"""

from __future__ import annotations

import importlib.util
import math
import time
from pathlib import Path

import numpy as np

from benchmarks import common as C

UPDATES_PER_BLOCK = 4.4  # _update calls per block in the 10-minute replay's profile
REPLAY_US_PER_BLOCK = 150.0  # row T1's CPU per block of the whole replay (events, summary)


def _kernels():
    import numba

    @numba.njit(cache=True)
    def update_row(x, P, H, y, R, max_step, i_ct, i_cp):
        n = x.shape[0]
        pht = np.empty(n)
        for i in range(n):
            s = 0.0
            for j in range(n):
                s += P[i, j] * H[j]
            pht[i] = s
        S = R
        for i in range(n):
            S += H[i] * pht[i]
        if not S > 0:
            return False
        k = y / S
        big = max(abs(pht[i_ct] * k), abs(pht[i_cp] * k))
        scale = max_step / big if big > max_step else 1.0
        for i in range(n):
            x[i] += pht[i] * k * scale
        r = 1.0 / math.sqrt(S)
        for i in range(n):
            for j in range(n):
                P[i, j] -= (pht[i] * r) * (pht[j] * r)
        return True

    @numba.njit(cache=True)
    def predict(x, P, F, Q):
        n = x.shape[0]
        xn = np.zeros(n)
        fp = np.zeros((n, n))
        for i in range(n):
            for k in range(n):
                xn[i] += F[i, k] * x[k]
                for j in range(n):
                    fp[i, j] += F[i, k] * P[k, j]
        x[:] = xn
        for i in range(n):
            for j in range(n):
                s = Q[i, j]
                for k in range(n):
                    s += fp[i, k] * F[j, k]
                P[i, j] = s

    return update_row, predict


def _size_mb(mod: str) -> float:
    spec = importlib.util.find_spec(mod)
    root = Path(spec.origin).parent
    return sum(p.stat().st_size for p in root.rglob("*") if p.is_file()) / 2**20


def per_call_us(fn, reset, n: int = 20000) -> float:
    best = math.inf
    for _ in range(3):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
            reset()
        best = min(best, (time.perf_counter() - t0) / n)
    t0 = time.perf_counter()
    for _ in range(n):
        reset()
    return (best - (time.perf_counter() - t0) / n) * 1e6


def main(argv=None) -> dict:
    ap = C.argparser(__doc__.splitlines()[0])
    ap.parse_args(argv)
    from hydrotwin.twin.estimator import ICP, ICT, Estimator
    from hydrotwin.twin.params import Params

    t0 = time.perf_counter()
    try:
        import numba  # noqa: F401
    except ImportError:
        print("numba is not installed (pip install numba): nothing to compare")
        return {}
    t_import = time.perf_counter() - t0
    update_row, predict = _kernels()
    rng = np.random.default_rng(1)
    a = rng.normal(size=(8, 8))
    P0 = a @ a.T * 1e-3 + np.eye(8) * 1e-4
    x0 = rng.normal(size=8) * 0.1
    H = rng.normal(size=8)
    est = Estimator(Params())
    step = est.cfg.max_log_step

    def reset_est():
        est.x[:] = x0
        est.P[:] = P0

    def reset_k():
        xk[:] = x0
        Pk[:] = P0

    xk, Pk = x0.copy(), P0.copy()
    t0 = time.perf_counter()
    update_row(xk, Pk, H, 0.01, 1.0, step, ICT, ICP)
    reset_k()
    est._predict(0.02)
    F, Q = est._F, est._q
    predict(xk, Pk, F, Q)
    t_first = time.perf_counter() - t0
    # the same numbers: one update, then one predict, each from the same start
    reset_est(), reset_k()
    est._update("p_cyl", 0.01, H, 1.0, (), math.inf)  # no gate: every update applied
    update_row(xk, Pk, H, 0.01, 1.0, step, ICT, ICP)
    same_update = np.allclose(est.x, xk, rtol=1e-12, atol=0) and np.allclose(est.P, Pk, rtol=1e-12, atol=1e-18)
    reset_est(), reset_k()
    est._predict(0.02)
    predict(xk, Pk, F, Q)
    same_predict = np.allclose(est.x, xk, rtol=1e-12, atol=0) and np.allclose(est.P, Pk, rtol=1e-12, atol=1e-18)

    u_np = per_call_us(lambda: est._update("p_cyl", 0.01, H, 1.0, (), math.inf), reset_est)
    u_nb = per_call_us(lambda: update_row(xk, Pk, H, 0.01, 1.0, step, ICT, ICP), reset_k)
    p_np = per_call_us(lambda: est._predict(0.02), reset_est)
    p_nb = per_call_us(lambda: predict(xk, Pk, F, Q), reset_k)
    saved = UPDATES_PER_BLOCK * (u_np - u_nb) + (p_np - p_nb)
    size = _size_mb("numba") + _size_mb("llvmlite")
    figs = [
        C.figure("scalar update (Jacobian row): numba / numpy", "-", u_nb, "us", None,
                 reference=u_np, ratio=u_nb / u_np, same=same_update),
        C.figure("predict x = F x, P = F P F' + Q: numba / numpy", "-", p_nb, "us", None,
                 reference=p_np, ratio=p_nb / p_np, same=same_predict),
        C.figure("saving per block (4.4 updates + 1 predict) / replay's cost per block", "-",
                 saved, "us", None, reference=REPLAY_US_PER_BLOCK, ratio=saved / REPLAY_US_PER_BLOCK),
        C.figure("import numba", "-", t_import, "s", None),
        C.figure("first calls: JIT (or the cache's load when run again)", "-", t_first, "s", None),
        C.figure("installed size, numba + llvmlite", "-", size, "MB", None),
    ]
    doc = {"command": "python -m benchmarks.compiled_kernels", "numba": numba.__version__,
           "same_update": same_update, "same_predict": same_predict, "figures": figs}
    return C.publish("compiled_kernels", "The EKF's linear algebra compiled with numba", doc, False)


if __name__ == "__main__":
    main()
