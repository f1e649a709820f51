"""The EKF's arithmetic (covariances, dp/dt windows) compiled with numba (``KERNELS["numba"]``).

The same kernels as ``ekf_numpy`` (whose docstring gives their arguments and math), as
loops over the 8 states, updating x, P and Ph in place. Each is compiled once for one
signature (C-contiguous float64 arrays) and cached beside this file (numba's ``cache=True``;
``NUMBA_CACHE_DIR`` moves the cache). ``Ph`` absent is passed to the compiled code as a flag and
a dummy array, so no second specialisation is compiled.

Rounding departs from the numpy path's: a sum here runs over the states in order, one term
after another (no fused multiply-add, no SIMD lanes: without ``fastmath`` LLVM neither contracts
nor reassociates, and ``tests/test_ekf_kernels.py`` checks the machine code for both), while
numpy's ``dot`` hands its 8-term sums to BLAS, which may split them over SIMD lanes. The two
agree to a few ulps of the terms each element sums (the same tests); these loops give the same
bits on every x86-64 CPU, which BLAS's kernels, chosen per CPU, need not.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from hydrotwin.twin.ekf_numpy import ICP, ICT

N = 8
_NO_PH = np.zeros((N, N))  # stands in for an absent Ph (never read or written)

_V = "float64[::1]"
_M = "float64[:, ::1]"


@njit(cache=True)
def _congruence(A, X, out):  # pragma: no cover - compiled
    """out = A X A' (F P F' of the predict, (I - K H) Ph (I - K H)' of the update), each sum
    in index order: (A X) first, then its rows against A's."""
    T = np.empty((N, N))
    for i in range(N):
        for j in range(N):
            s = 0.0
            for k in range(N):
                s += A[i, k] * X[k, j]
            T[i, j] = s
    for i in range(N):
        for j in range(N):
            s = 0.0
            for k in range(N):
                s += T[i, k] * A[j, k]
            out[i, j] = s


@njit(f"void({_V}, {_M}, {_M}, boolean, {_M}, {_M})", cache=True)
def _predict(x, P, Ph, has_ph, F, q):  # pragma: no cover - compiled
    xn = np.empty(N)
    for i in range(N):
        s = 0.0
        for k in range(N):
            s += F[i, k] * x[k]
        xn[i] = s
    x[:] = xn
    M = np.empty((N, N))
    for m in range(2 if has_ph else 1):
        A = P if m == 0 else Ph
        _congruence(F, A, M)
        for i in range(N):
            for j in range(N):
                A[i, j] = M[i, j] + q[i, j]


@njit(cache=True)
def _pht(P, H, j, consider, R, out):  # pragma: no cover - compiled
    """out = P H_c'; returns S = H_c P H_c' + R."""
    if j >= 0:
        for i in range(N):
            out[i] = P[i, j]
        return P[j, j] + R
    for i in range(N):
        s = 0.0
        for k in range(N):
            if k != consider:
                s += P[i, k] * H[k]
        out[i] = s
    s = 0.0
    for k in range(N):
        if k != consider:
            s += H[k] * out[k]
    return s + R


@njit(f"UniTuple(float64, 2)({_M}, {_M}, boolean, {_V}, int64, int64, float64, float64)",
      cache=True)
def _innovation(P, Ph, has_ph, H, j, consider, R, y):  # pragma: no cover - compiled
    pht = np.empty(N)
    S = _pht(P, H, j, consider, R, pht)
    if not S > 0:
        return S, math.nan
    if not has_ph:
        return S, y * y / S
    if j >= 0:
        return S, y * y / (Ph[j, j] + R)
    s = 0.0
    for i in range(N):
        r = 0.0
        for k in range(N):
            r += Ph[i, k] * H[k]
        s += H[i] * r
    return S, y * y / (s + R)


@njit(f"void({_V}, {_M}, {_M}, boolean, {_V}, int64, int64, float64, float64, float64)",
      cache=True)
def _apply(x, P, Ph, has_ph, H, j, consider, y, R, max_log_step):  # pragma: no cover - compiled
    pht = np.empty(N)
    S = _pht(P, H, j, consider, R, pht)
    ys = y / S
    big = max(abs(pht[ICT] * ys), abs(pht[ICP] * ys))
    f = 1.0
    if big > max_log_step:
        f = max_log_step / big
    for i in range(N):
        if i != consider:
            x[i] += pht[i] * ys * f
    r = math.sqrt(S)
    u = np.empty(N)
    for i in range(N):
        u[i] = pht[i] / r
    var_c = P[consider, consider] if consider >= 0 else 0.0
    w = math.sqrt(f * (2.0 - f)) if f != 1.0 else 1.0
    for i in range(N):
        for k in range(N):
            P[i, k] -= (u[i] * w) * (u[k] * w)
    if f != 1.0 and consider >= 0:
        c = (f - f * f) * u[consider]
        for i in range(N):
            P[consider, i] += c * u[i]
        for i in range(N):
            P[i, consider] += c * u[i]
    if consider >= 0:
        P[consider, consider] = var_c
    if not has_ph:
        return
    # Ph = (I - K H) Ph (I - K H)' + K R K', symmetrised, with the gain taken (f K_c) and the
    # reading's true row H
    K = np.empty(N)
    for i in range(N):
        K[i] = 0.0 if i == consider else pht[i] * (f / S)
    A = np.empty((N, N))
    for i in range(N):
        for k in range(N):
            hk = (1.0 if k == j else 0.0) if j >= 0 else H[k]
            A[i, k] = (1.0 if i == k else 0.0) - K[i] * hk
    M = np.empty((N, N))
    _congruence(A, Ph, M)
    for i in range(N):
        for k in range(N):
            Ph[i, k] = 0.5 * (M[i, k] + M[k, i]) + (K[i] * K[k]) * R


@njit(f"Tuple((boolean, float64, float64))({_V}, {_M}, {_M}, boolean, {_V}, int64, int64, "
      "float64, float64, float64, float64, float64, boolean)", cache=True)
def _update(x, P, Ph, has_ph, H, j, consider, y, R, max_log_step, gate, far,
            far_by_s):  # pragma: no cover - compiled
    S, nis = _innovation(P, Ph, has_ph, H, j, consider, R, y)
    if not S > 0 or nis > gate or (y * y / S if far_by_s else nis) > far:
        return False, S, nis
    _apply(x, P, Ph, has_ph, H, j, consider, y, R, max_log_step)
    return True, S, nis


@njit(f"boolean({_V}, {_M}, {_M}, boolean, {_V}, {_V})", cache=True)
def _sanitise(x, P, Ph, has_ph, lo, hi):  # pragma: no cover - compiled
    finite = True
    for i in range(N):
        v = x[i]  # comparisons, not min/max: NaN stays NaN (the caller restarts on it)
        if v < lo[i]:
            v = lo[i]
        if v > hi[i]:
            v = hi[i]
        x[i] = v
        finite = finite and math.isfinite(v)
    for m in range(2 if has_ph else 1):
        A = P if m == 0 else Ph
        for i in range(N):
            for k in range(N):
                finite = finite and math.isfinite(A[i, k])
    if not finite:
        return False
    for m in range(2 if has_ph else 1):
        A = P if m == 0 else Ph
        for i in range(N):
            if A[i, i] <= 0:
                A[i, i] = 1e-12
    return True


def predict(x, P, Ph, F, FT, q):
    """x = F x, P = F P F' + Q, Ph = F Ph F' + Q, in place."""
    _predict(x, P, _NO_PH if Ph is None else Ph, Ph is not None, F, q)
    return x, P, Ph


def innovation(P, Ph, H, j, consider, R, y):
    """(S, NIS, None): ``apply`` recomputes P H' (cheaper here than handing it over)."""
    S, nis = _innovation(P, _NO_PH if Ph is None else Ph, Ph is not None, H, j, consider, R, y)
    return S, nis, None


def apply(x, P, Ph, H, j, consider, y, R, max_log_step, S, pre):
    """The scalar update, in place (``S`` and ``pre`` unused: recomputed)."""
    _apply(x, P, _NO_PH if Ph is None else Ph, Ph is not None, H, j, consider, y, R,
           max_log_step)
    return x, P, Ph


def update(x, P, Ph, H, j, consider, y, R, max_log_step, gate, far=math.inf, far_by_s=False):
    """(applied, S, NIS, x, P, Ph): ``innovation`` and, unless gated or far, ``apply``, in one
    call."""
    applied, S, nis = _update(x, P, _NO_PH if Ph is None else Ph, Ph is not None, H, j, consider,
                              y, R, max_log_step, gate, far, far_by_s)
    return applied, S, nis, x, P, Ph


def sanitise(x, P, Ph, lo, hi):
    """(finite, P, Ph), in place."""
    return _sanitise(x, P, _NO_PH if Ph is None else Ph, Ph is not None, lo, hi), P, Ph


# -- the dp/dt windows (ekf_numpy's docstrings): the same sums in the same order ---------------

@njit(f"boolean({_V}, {_V}, int64[::1], float64, float64)", cache=True)
def window_push(t_buf, p_buf, count, t, p):  # pragma: no cover - compiled
    if not math.isfinite(p):
        count[0] = 0
        return False
    n = t_buf.shape[0]
    k = count[0]
    if k == n:
        for i in range(n - 1):
            t_buf[i] = t_buf[i + 1]
            p_buf[i] = p_buf[i + 1]
        k -= 1
    t_buf[k] = t
    p_buf[k] = p
    count[0] = k + 1
    return k + 1 == n


@njit(cache=True)
def _mean(a):  # pragma: no cover - compiled
    """The mean of ``a``, its sum taken term by term from the first."""
    s = 0.0
    for i in range(a.shape[0]):
        s += a[i]
    return s / a.shape[0]


@njit(f"Tuple((float64, float64, float64, boolean))({_V}, {_V}, float64, float64)", cache=True)
def window_fit(t_buf, p_buf, s0, ringing_ratio):  # pragma: no cover - compiled
    n = t_buf.shape[0]
    t_mean = _mean(t_buf)
    # the deviations t - t_mean recomputed in each loop (the same numbers): an array of them
    # would be filled with packed (SIMD) subtractions, exact too, but beyond the check that
    # no packed arithmetic is in the machine code (tests/test_ekf_kernels.py)
    sxx = 0.0
    for i in range(n):
        d = t_buf[i] - t_mean
        sxx += d * d
    if sxx <= 0:
        return math.nan, math.nan, math.nan, False
    p_mean = _mean(p_buf)
    sxy = 0.0
    for i in range(n):
        sxy += (t_buf[i] - t_mean) * (p_buf[i] - p_mean)
    slope = sxy / sxx
    rss = 0.0
    for i in range(n):
        r = p_buf[i] - p_mean - slope * (t_buf[i] - t_mean)
        rss += r * r
    q = rss / (n - 2)
    var = q if q > s0 * s0 else s0 * s0  # noqa: FURB136 - Python's max(s0 * s0, q), NaN and all
    return slope, math.sqrt(var / sxx), p_mean, var > ringing_ratio * s0 * s0


@njit(f"Tuple((float64, float64, float64, boolean))({_V}, {_V}, int64[::1], float64, float64, "
      "float64, float64)", cache=True)
def window_push_fit(t_buf, p_buf, count, t, p, s0, ringing_ratio):  # pragma: no cover - compiled
    if not window_push(t_buf, p_buf, count, t, p):
        return math.nan, math.nan, math.nan, False
    return window_fit(t_buf, p_buf, s0, ringing_ratio)


@njit(f"Tuple((float64, float64, float64, boolean, float64, float64, boolean, float64, float64))"
      f"({_V}, {_V}, int64[::1], {_V}, {_V}, int64[::1], {_V}, {_V}, int64[::1], float64, float64, "
      "float64, float64, float64, float64, float64, float64)", cache=True)
def _block_windows(ct, cp, cc, pt, pp, pc, xt, xp, xc, t, p_cap, p_pump, t_x, x, s0_p, s0_x,
                   ringing_ratio):  # pragma: no cover - compiled
    dpdt, s_dpdt, p_a, rings = window_push_fit(ct, cp, cc, t, p_cap, s0_p, ringing_ratio)
    dps_dt, s_dps, _, _ = window_push_fit(pt, pp, pc, t, p_pump, s0_p, ringing_ratio)
    full = window_push(xt, xp, xc, t_x, x)
    v = s_v = math.nan
    if full:
        v, s_v, _, _ = window_fit(xt, xp, s0_x, ringing_ratio)
    return dpdt, s_dpdt, p_a, rings, dps_dt, s_dps, full, v, s_v


def block_windows(cap, pump, pos, t, p_cap, p_pump, t_x, x, s0_p, s0_x, ringing_ratio):
    """A block's three windows in one call (``ekf_numpy.block_windows``)."""
    return _block_windows(cap[0], cap[1], cap[2], pump[0], pump[1], pump[2], pos[0], pos[1],
                          pos[2], t, p_cap, p_pump, t_x, x, s0_p, s0_x, ringing_ratio)
