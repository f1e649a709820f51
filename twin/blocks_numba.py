"""The block builder's per-sample arithmetic compiled with numba (``BLOCK_KERNELS["numba"]``).

``blocks._stuck_flags`` and ``blocks._robust_means`` are about thirty numpy calls each over a
drain's [blocks, samples, channels] array: a live worker's hundred messages a drain spent about
1.4 ms in them, a pass over memory per call. Here each is one loop over the samples, for the
common case only, and the numpy code stays the reference and the rest:

- ``stuck_common``: the stuck state after a chunk where no run of equal readings is longer
  than its channel's ``stuck_s`` (then no sample is stuck: only the learned repeat rate and the
  runs move on). Where one is longer, it says so and the caller takes ``_stuck_flags``.
- ``robust_means_common``: per block the median, and for the blocks none of whose readings is
  beyond ``spike_sigma`` floors of it (no spike possible: 97 % of a live fleet's blocks) the
  mean and the readings it took. The caller takes ``_robust_means`` for the others.

Same numbers, bit for bit, as the numpy code (tests/test_blocks_kernels.py): comparisons,
integer counts, and each mean's sum taken from 0.0 a reading at a time, as numpy's reduction
over the samples' axis takes it (a missing one adds 0.0; a block of -0.0 means 0.0). Compiled
once and cached beside this file, as ``ekf_numba``.
"""

from __future__ import annotations

import numpy as np
from numba import njit


_M = "float64[:, ::1]"
_I = "int64[:, ::1]"


@njit(f"({_M}, float64[:, :, ::1], float64[::1], float64[::1], {_M}, {_M}, {_I}, {_I}, {_I})",
      cache=True)
def stuck_common(t, v, exempt, stuck_after, last_val, last_change_t, run_rows, tot_changes,
                 tot_rows):  # pragma: no cover - compiled
    """(long, last_val, last_change_t, run_rows, tot_changes, tot_rows) for ``t`` [builders,
    rows], ``v`` [builders, rows, channels] and the builders' state before (``blocks._STATE``'s
    arrays, [builders, channels]): the state after, as ``_stuck_flags`` leaves it where no
    sample is stuck. ``long`` True: a run is longer than its channel's stuck time somewhere,
    and the state returned is not to be used."""
    a_n, r_n, c_n = v.shape
    lv = last_val.copy()
    lct = last_change_t.copy()
    rr = run_rows.copy()
    tc = tot_changes.copy()
    tr = tot_rows.copy()
    for a in range(a_n):
        for c in range(c_n):
            ex = exempt[c]
            after = stuck_after[c]
            prev = last_val[a, c]  # the sample before this one (NaN or not), as _stuck_flags
            t_ch = last_change_t[a, c]
            last = -1  # the last change's row
            n_read = 0  # readings so far in the chunk
            n_at_last = 0  # ... up to the last change, itself included
            last_read = -1
            new_ch = 0
            for r in range(r_n):
                x = v[a, r, c]
                reading = x == x
                if reading and (x != prev or x == ex):
                    last = r
                    t_ch = t[a, r]
                if t[a, r] - t_ch > after:
                    return True, lv, lct, rr, tc, tr
                if reading:
                    n_read += 1
                    last_read = r
                    if last == r:
                        n_at_last = n_read
                        if prev == prev:
                            new_ch += 1
                prev = x
            tc[a, c] = tot_changes[a, c] + new_ch
            tr[a, c] = tot_rows[a, c] + n_read
            rr[a, c] = n_read - n_at_last + 1 if last >= 0 else n_read + run_rows[a, c]
            if last_read >= 0:
                lv[a, c] = v[a, last_read, c]
            lct[a, c] = t_ch
    return False, lv, lct, rr, tc, tr


@njit("(float64[:, :, ::1], float64[::1], float64)", cache=True)
def robust_means_common(grid, floor, sigma):  # pragma: no cover - compiled
    """(mean, count, maybe, missing) of ``grid`` [blocks, slots, channels] (NaN: no reading):
    ``maybe`` per block, a reading beyond ``sigma`` times its channel's ``floor`` from its
    median (only there can the MAD test find a spike); for the other blocks the mean of each
    channel's readings and their number (NaN and 0 without any) and which slots hold none. The
    rows of ``maybe`` blocks are left for ``_robust_means``."""
    nb, n, ch = grid.shape
    mean = np.full((nb, ch), np.nan)
    cnt = np.zeros((nb, ch), np.int64)
    maybe = np.zeros(nb, np.bool_)
    missing = np.zeros((nb, n, ch), np.bool_)
    buf = np.empty(n)
    for b in range(nb):
        for c in range(ch):
            k = 0
            for i in range(n):
                x = grid[b, i, c]
                if x == x:
                    buf[k] = x
                    k += 1
            if k == 0:
                continue  # no reading, no spike: NaN, 0, all missing (set below)
            s = np.sort(buf[:k])
            med = (s[(k - 1) // 2] + s[k // 2]) * 0.5
            lim = sigma * floor[c]
            for i in range(n):
                if abs(grid[b, i, c] - med) > lim:
                    maybe[b] = True
        if maybe[b]:
            continue
        for c in range(ch):
            total = 0.0  # numpy's sum over the samples' axis: from 0.0, a sample at a time
            k = 0
            for i in range(n):
                x = grid[b, i, c]
                if x == x:
                    total += x
                    k += 1
                else:
                    missing[b, i, c] = True
            cnt[b, c] = k
            if k > 0:
                mean[b, c] = total / k
    return mean, cnt, maybe, missing
