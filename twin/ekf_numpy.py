"""The EKF's arithmetic (covariances, dp/dt windows) in numpy: the reference (``KERNELS["numpy"]``).

The kernels, the same in every implementation (``ekf_numba`` is the compiled one):

- ``predict(x, P, Ph, F, FT, q)``: x = F x, P = F P F' + Q (and the actual covariance ``Ph``).
- ``innovation(P, Ph, H, j, consider, R, y)``: a scalar reading's innovation variance
  S = H_c P H_c' + R (H_c: H with the consider state's element zeroed) and its normalised square
  y^2 / (H Ph H' + R), judged by the actual covariance where there is one; plus ``pre``, what
  ``apply`` may reuse (here P H_c').
- ``apply(x, P, Ph, H, j, consider, y, R, max_log_step, S, pre)``: the update itself (the gain,
  the staged log step, the Joseph form of P and of Ph). ``pre=None``: S and P H' recomputed
  (P changed since ``innovation``).
- ``update(x, P, Ph, H, j, consider, y, R, max_log_step, gate, far=inf, far_by_s=False)``:
  ``innovation``, and ``apply`` unless S is not positive, the NIS is beyond ``gate``, or the
  reading is ``far`` (its NIS, or with ``far_by_s`` y^2 / S, beyond ``far``: the one-sided
  meter's test of a run), in one call (a compiled implementation saves a call a reading):
  (applied, S, NIS, x, P, Ph). Not applied, nothing has changed.
- ``window_push(t_buf, p_buf, count, t, p)``, ``window_fit(t_buf, p_buf, s0, ringing_ratio)``
  and ``window_push_fit`` (the two in one call): the dp/dt windows' least-squares lines (their
  docstrings here; the estimator's ``_block_windows`` gives the reasons).
- ``block_windows(cap, pump, pos, t, p_cap, p_pump, t_x, x, s0_p, s0_x, ringing_ratio)``: a
  block's three windows (each a (times, values, count) triple) in one call: the cap and the pump
  line pressures' ``window_push_fit``, the positions' ``window_push`` and, once full, their
  ``window_fit``: (dp_A/dt, its sigma, mean p_A, rings, dp_s/dt, its sigma, positions full,
  speed, its sigma); NaN where a window is not full.
- ``sanitise(x, P, Ph, lo, hi)``: x clamped to [lo, hi]; False if anything is not finite, else
  any variance <= 0 set to 1e-12.

Arguments: ``x`` the state (8), ``P`` its covariance (8x8), ``Ph`` the estimate's actual error
covariance while a consider state is taken as known, else None; ``H`` the reading's Jacobian row
(8), or ``j`` >= 0 the one state it measures directly (H = e_j; ``H`` is then not read);
``consider`` the index of a consider state, or -1. Each returns the new (x, P, Ph) where it
changes them; an implementation may update the arrays passed in place. The math and its
reasons are in ``estimator.Estimator._update``'s docstring.
"""

from __future__ import annotations

import math

import numpy as np

IX, IV, IA, IM, ICT, ICP, IEM, IG = range(8)
_EYE8 = np.eye(8)  # never written: copied where a matrix starts as the identity
_sum = np.add.reduce  # what ndarray.sum calls, without its Python wrapper


def predict(x: np.ndarray, P: np.ndarray, Ph: np.ndarray | None, F: np.ndarray, FT: np.ndarray,
            q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """x = F x, P = F P F' + Q, Ph = F Ph F' + Q (ndarray.dot: the same product as @, with
    less call overhead on 8x8)."""
    x = F.dot(x)
    P = F.dot(P).dot(FT) + q
    if Ph is not None:
        Ph = F.dot(Ph).dot(FT) + q
    return x, P, Ph


def _pht(P: np.ndarray, H: np.ndarray, j: int, consider: int, R: float
         ) -> tuple[np.ndarray, float]:
    """(P H_c', H_c P H_c' + R). For H = e_j, P's column j (a view: read it before P changes)
    and its element jj, the same numbers without the products by zero."""
    if j >= 0:
        return P[:, j], P.item(j, j) + R
    if consider >= 0:
        H = H.copy()
        H[consider] = 0.0
    PHt = P.dot(H)
    return PHt, float(H.dot(PHt)) + R


def innovation(P: np.ndarray, Ph: np.ndarray | None, H: np.ndarray, j: int, consider: int,
               R: float, y: float) -> tuple[float, float, np.ndarray]:
    """(S, NIS, P H_c'); NIS is NaN where S is not positive."""
    PHt, S = _pht(P, H, j, consider, R)
    if not S > 0:
        return S, math.nan, PHt
    if Ph is None:
        nis = y * y / S
    elif j >= 0:
        nis = y * y / (Ph.item(j, j) + R)
    else:
        nis = y * y / (float(H.dot(Ph.dot(H))) + R)
    return S, nis, PHt


def update(x: np.ndarray, P: np.ndarray, Ph: np.ndarray | None, H: np.ndarray, j: int,
           consider: int, y: float, R: float, max_log_step: float, gate: float,
           far: float = math.inf, far_by_s: bool = False
           ) -> tuple[bool, float, float, np.ndarray, np.ndarray, np.ndarray | None]:
    """``innovation``, then ``apply`` with its P H' unless S <= 0, NIS > ``gate`` or the
    reading is far (NIS, or y^2 / S with ``far_by_s``, > ``far``)."""
    S, nis, pre = innovation(P, Ph, H, j, consider, R, y)
    if not S > 0 or nis > gate or (y * y / S if far_by_s else nis) > far:
        return False, S, nis, x, P, Ph
    x, P, Ph = apply(x, P, Ph, H, j, consider, y, R, max_log_step, S, pre)
    return True, S, nis, x, P, Ph


def propagate_honest(Ph: np.ndarray, K: np.ndarray, H: np.ndarray, j: int, R: float
                     ) -> np.ndarray:
    """``Ph`` through an update with gain K (from ``P``, not optimal for ``Ph``) of a reading
    whose true Jacobian row is H: the Joseph form (I - K H) Ph (I - K H)' + K R K', as products
    (expanded, its terms cancel to a few digits where the reading is precise)."""
    if j >= 0:
        A = _EYE8.copy()
        A[:, j] -= K
    else:
        A = _EYE8 - K[:, None] * H
    M = A.dot(Ph).dot(A.T)
    # symmetrised: the two triangles of a product of three round differently, and a gain
    # that is not optimal for Ph does not damp the difference (left alone it grew until the
    # covariance was indefinite where Ph became P at a separation)
    return 0.5 * (M + M.T) + (K[:, None] * K) * R


def apply(x: np.ndarray, P: np.ndarray, Ph: np.ndarray | None, H: np.ndarray, j: int,
          consider: int, y: float, R: float, max_log_step: float, S: float,
          pre: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """The scalar update of innovation y (x and P in place; Ph anew)."""
    if pre is None:
        PHt, S = _pht(P, H, j, consider, R)
    else:
        PHt = pre
    dx = PHt * (y / S)  # K y with the gain K = P H' / S
    # a linearised step in a log state beyond one e-fold overshoots: take it in stages, with
    # the gain f K of the step taken (below: the covariance of that gain, not of K's)
    big = max(abs(dx[ICT]), abs(dx[ICP]))
    f = 1.0
    if big > max_log_step:
        f = max_log_step / big
        dx *= f
    if Ph is not None:
        K = PHt * (f / S)  # before P changes (PHt may be a view of it)
        if consider >= 0:
            K[consider] = 0.0
    if consider >= 0:
        dx[consider] = 0.0
    x += dx
    # Joseph form (I - K H) P (I - K H)' + K R K' with the optimal gain, written out for a
    # scalar update: P - K (PH')' - (PH') K' + S K K' = P - (PH')(PH')' / S. As u u' with
    # u = PH' / sqrt(S) it is symmetric to the last bit (one product, no np.outer)
    u = PHt / math.sqrt(S)
    # with a consider state's gain zeroed, K_c = K - K_j e_j, the same Joseph form is
    # P - u u' + u_j^2 e_j e_j': its covariances updated, its own variance kept (exactly)
    var_c = None if consider < 0 else P.item(consider, consider)
    if f == 1.0:
        P -= u[:, None] * u
    else:
        # a staged step's gain f K_c in the same Joseph form: P - (2f - f^2) u u'
        # + (f - f^2) u_j (e_j u' + u e_j') (+ the consider's own variance kept). Shrunk as
        # for the whole step, P had the state a few sigma short of the reading's with a
        # narrow sigma, and the next readings were gated out
        w = u * math.sqrt(f * (2.0 - f))
        P -= w[:, None] * w
        if var_c is not None:
            cu = (f - f * f) * u.item(consider) * u
            P[consider, :] += cu
            P[:, consider] += cu
    if var_c is not None:
        P[consider, consider] = var_c
    if Ph is not None:
        Ph = propagate_honest(Ph, K, H, j, R)
    return x, P, Ph


def _positive_diagonal(P: np.ndarray) -> np.ndarray:
    """A finite covariance with any variance <= 0 set to 1e-12 (P itself if there is none;
    the min of Python floats is exact). (Set, not raised by adding 1e-12 - d: for |d| above
    about 1e4 that sum rounds to exactly 0, a variance that no update can move.)"""
    if min(P.diagonal().tolist()) > 0:
        return P
    out = P.copy()
    i = np.flatnonzero(P.diagonal() <= 0)
    out[i, i] = 1e-12
    return out


def sanitise(x: np.ndarray, P: np.ndarray, Ph: np.ndarray | None, lo: np.ndarray,
             hi: np.ndarray) -> tuple[bool, np.ndarray, np.ndarray | None]:
    """(finite, P, Ph): x clamped in place (NaN stays NaN: the caller restarts on it)."""
    np.maximum(x, lo, out=x)
    np.minimum(x, hi, out=x)
    # P stays symmetric by construction (F P F' + Q and u u' updates): no re-symmetrising.
    # A sum is finite only if every term is (inf - inf is nan): one check for the lot
    # (np.add.reduce is what ndarray.sum calls, without its Python wrapper)
    if not (math.isfinite(_sum(x)) and math.isfinite(_sum(P, None))
            and (Ph is None or math.isfinite(_sum(Ph, None)))):
        return False, P, Ph
    return True, _positive_diagonal(P), None if Ph is None else _positive_diagonal(Ph)


# -- the dp/dt windows: a window of n blocks is (t_buf, p_buf, count), two float arrays of n,
# oldest first, and count[0] the blocks held (an int64 array of one, updated in place) ----------

def window_push(t_buf: np.ndarray, p_buf: np.ndarray, count: np.ndarray, t: float,
                p: float) -> bool:
    """Add a block's (t, p) to the window, the oldest dropped once it holds n; a reading that is
    not finite empties it. True once it holds n blocks."""
    if not math.isfinite(p):
        count[0] = 0
        return False
    n = len(t_buf)
    k = int(count[0])
    if k == n:
        t_buf[:-1] = t_buf[1:]
        p_buf[:-1] = p_buf[1:]
        k -= 1
    t_buf[k] = t
    p_buf[k] = p
    count[0] = k + 1
    return k + 1 == n


def window_fit(t_buf: np.ndarray, p_buf: np.ndarray, s0: float, ringing_ratio: float
               ) -> tuple[float, float, float, bool]:
    """Least-squares line through a full window: (slope, its standard error, the mean, whether
    it rings: its scatter about the line beyond ``ringing_ratio`` times the variance of ``s0``,
    a block's 1-sigma noise). Each sum is taken term by term, oldest first."""
    ts, ps = t_buf.tolist(), p_buf.tolist()
    n = len(ts)
    # slope = sum (t - t_mean)(p - p_mean) / sxx, sxx = sum (t - t_mean)^2
    st = 0.0
    for a in ts:
        st += a
    t_mean = st / n
    dev = [a - t_mean for a in ts]
    sxx = 0.0
    for d in dev:
        sxx += d * d
    if sxx <= 0:
        return math.nan, math.nan, math.nan, False
    sp = 0.0
    for b in ps:
        sp += b
    p_mean = sp / n
    sxy = 0.0
    for d, b in zip(dev, ps):
        sxy += d * (b - p_mean)
    slope = sxy / sxx
    # the slope's standard error: from the blocks' noise, or from the scatter about the line
    # where that is larger (a piston ringing on its oil column, a transient): the window is
    # then no line, and its slope no measurement of the rate
    rss = 0.0
    for d, b in zip(dev, ps):
        r = b - p_mean - slope * d
        rss += r * r
    q = rss / (n - 2)
    var = max(s0 * s0, q)
    return slope, math.sqrt(var / sxx), p_mean, var > ringing_ratio * s0 * s0


def window_push_fit(t_buf: np.ndarray, p_buf: np.ndarray, count: np.ndarray, t: float,
                    p: float, s0: float, ringing_ratio: float
                    ) -> tuple[float, float, float, bool]:
    """``window_push``, then ``window_fit`` once the window is full (NaNs and False before)."""
    if not window_push(t_buf, p_buf, count, t, p):
        return math.nan, math.nan, math.nan, False
    return window_fit(t_buf, p_buf, s0, ringing_ratio)


def block_windows(cap: tuple, pump: tuple, pos: tuple, t: float, p_cap: float, p_pump: float,
                  t_x: float, x: float, s0_p: float, s0_x: float, ringing_ratio: float
                  ) -> tuple[float, float, float, bool, float, float, bool, float, float]:
    """A block's three windows (the module docstring): the same calls one by one."""
    dpdt, s_dpdt, p_a, rings = window_push_fit(*cap, t, p_cap, s0_p, ringing_ratio)
    dps_dt, s_dps, _, _ = window_push_fit(*pump, t, p_pump, s0_p, ringing_ratio)
    full = window_push(*pos, t_x, x)
    v = s_v = math.nan
    if full:
        v, s_v, _, _ = window_fit(pos[0], pos[1], s0_x, ringing_ratio)
    return dpdt, s_dpdt, p_a, rings, dps_dt, s_dps, full, v, s_v
