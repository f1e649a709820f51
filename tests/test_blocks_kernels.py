"""The block builder's compiled loops (``twin/blocks_numba.py``) against its numpy code.

``blocks._stuck`` and ``blocks._means`` take the compiled common case (no run long enough to
judge; no block where a spike is possible) and hand the rest to ``_stuck_flags`` and
``_robust_means``. Whichever path a chunk takes, the blocks and the state after must be the
numpy code's, bit for bit: on random chunks with missing readings, held and exempt values,
spikes, long runs, -0.0 and sums whose order shows in the last bit, and on the shipped
recording with sensor faults fed through two builders.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("numba")

from hydrotwin.adapters.runtime.replay_source import ReplaySource
from hydrotwin.twin import blocks as B
from hydrotwin.twin.blocks import N_CH, BlockBuilder, BlockConfig

REC = Path(__file__).resolve().parents[1] / "recordings"


def _state(rng, k: int, t0: np.ndarray) -> dict[str, np.ndarray]:
    """Builders' stuck state as a chunk starting at ``t0`` [k, 1] may find it: last values
    (some missing), last change times just before, runs and the learned counts."""
    last = rng.normal(size=(k, N_CH))
    last[rng.random((k, N_CH)) < 0.1] = np.nan
    return {"_last_val": last, "_last_change_t": t0 - rng.random((k, N_CH)) * 0.02,
            "_run_rows": rng.integers(0, 5, (k, N_CH)), "_tot_changes": rng.integers(0, 500, (k, N_CH)),
            "_tot_rows": rng.integers(500, 1000, (k, N_CH))}


def _chunk(rng, k: int, rows: int, hold: int) -> tuple[np.ndarray, np.ndarray]:
    """t [k, rows] at 1 kHz, v [k, rows, channels]: noise quantised to a few levels (repeats),
    missing readings, exempt zeros and runs of ``hold`` equal samples on some channels."""
    t = np.arange(rows)[None, :] * 1e-3 + rng.random((k, 1))
    v = np.round(rng.normal(size=(k, rows, N_CH)) * 20) / 20
    v[rng.random(v.shape) < 0.05] = np.nan
    v[rng.random(v.shape) < 0.03] = 0.0
    for _ in range(k):
        a, c, r0 = rng.integers(k), rng.integers(N_CH), rng.integers(rows)
        v[a, r0:r0 + hold, c] = v[a, r0, c] if np.isfinite(v[a, r0, c]) else 1.25
    return t, v


def _long_anywhere(b: BlockBuilder, st, t, v) -> bool:
    """A run longer than its channel's stuck time, sample by sample (an independent loop)."""
    for a in range(v.shape[0]):
        for c in range(N_CH):
            prev, t_ch = st["_last_val"][a, c], st["_last_change_t"][a, c]
            for r in range(v.shape[1]):
                x = v[a, r, c]
                if x == x and (x != prev or x == b._exempt[c]):
                    t_ch = t[a, r]
                if t[a, r] - t_ch > b._stuck_after[c]:
                    return True
                prev = x
    return False


@pytest.mark.parametrize("seed", range(8))
def test_stuck_loop_gives_stuck_flags_state_or_hands_over(seed):
    rng = np.random.default_rng(seed)
    fast, ref = BlockBuilder(BlockConfig(), "numba"), BlockBuilder(BlockConfig(), "numpy")
    k, m, n = 7, 2, 20
    handed = taken = 0
    for hold in (1, 5, 12, 40, 80) * 3:
        t, v = _chunk(rng, k, m * n, hold)
        st = _state(rng, k, t[:, :1])
        starts, block_of = np.arange(m) * n, np.repeat(np.arange(m), n)
        got_st, want_st = dict(st), dict(st)
        want = B._stuck_flags(ref, want_st, t, v, starts, block_of)
        long = fast._k.stuck_common(t, v, fast._exempt, fast._stuck_after,
                                    *(st[name] for name in B._STUCK_STATE))[0]
        assert long == _long_anywhere(ref, st, t, v)
        got = B._stuck(fast, got_st, t, v, starts, block_of)
        assert got.tobytes() == want.tobytes()
        for name in B._STUCK_STATE:
            assert got_st[name].dtype == want_st[name].dtype
            assert got_st[name].tobytes() == want_st[name].tobytes(), name
        handed += long
        taken += not long
    assert handed and taken  # both paths were taken


def _grid(rng, nb: int, n: int) -> np.ndarray:
    """Blocks of readings around each channel's level, some missing, some spikes, some channels
    empty, -0.0, and magnitudes whose sum depends on its order."""
    floor = np.asarray(BlockConfig().spike_floor)
    g = rng.normal(size=(nb, 1, N_CH)) * 100 * floor + rng.normal(size=(nb, n, N_CH)) * floor
    g[rng.random(g.shape) < 0.1] = np.nan
    spikes = rng.random(g.shape) < 0.004
    g[spikes] += 50 * floor[np.nonzero(spikes)[2]]
    g[rng.integers(nb), :, rng.integers(N_CH)] = np.nan
    g[rng.integers(nb), :, rng.integers(N_CH)] = -0.0
    a = rng.integers(nb)
    g[a, :, 0] = np.where(np.arange(n) % 2, 1e16, 1.0) + 3.0 * np.arange(n)  # order shows
    return g


@pytest.mark.parametrize("seed", range(8))
def test_means_loop_gives_robust_means(seed):
    rng = np.random.default_rng(seed)
    fast = BlockBuilder(BlockConfig(), "numba")
    grid = _grid(rng, 300, 20)
    want = B._robust_means(fast.config, grid)
    got = B._means(fast, grid)
    for g, w in zip(got, want):
        assert g.dtype == w.dtype and g.shape == w.shape
        assert g.tobytes() == w.tobytes()
    maybe = fast._k.robust_means_common(grid, fast._floor, fast.config.spike_sigma)[2]
    assert 0 < maybe.sum() < len(grid)  # both paths were taken
    assert want[2].sum() > 0  # spikes were found (numpy's path)


def test_a_recording_with_sensor_faults_gives_the_same_blocks_either_way():
    """The shipped recording with dropouts, stuck readings, spikes and lost frames, its first
    minute fed in chunks of 1 to 90 samples to a compiled and a numpy builder: the same blocks,
    field by field, and the same spikes."""
    parts = []
    for _, c in ReplaySource(REC / "sensor-faults.log.gz"):
        parts.append(c)
        if c.t_s[-1] - parts[0].t_s[0] > 60.0:
            break
    raw = np.concatenate([p.seq for p in parts])
    u = np.concatenate([[0], np.cumsum(np.diff(raw) % 256)])
    t, v, f = (np.concatenate([getattr(p, a) for p in parts]) for a in ("t_s", "values", "faulty"))
    cuts = np.cumsum(np.random.default_rng(0).integers(1, 90, len(u) // 20))
    cuts = np.unique(np.r_[cuts[cuts < len(u)], len(u)])
    fast, ref = BlockBuilder(BlockConfig(), "numba"), BlockBuilder(BlockConfig(), "numpy")
    n = 0
    for a, b in zip(np.r_[0, cuts[:-1]], cuts):
        got, want = fast.feed(u[a:b], t[a:b], v[a:b], f[a:b]), ref.feed(u[a:b], t[a:b], v[a:b], f[a:b])
        assert len(got) == len(want)
        for bf, br in zip(got, want):
            for name in ("t_s", "t_mid_s", "first_seq", "received", "spikes"):
                assert getattr(bf, name) == getattr(br, name)
            for name in ("mean", "count", "faulty", "stuck", "flagged", "stuck_any", "dropped",
                         "t_offset_s"):
                x, y = getattr(bf, name), getattr(br, name)
                assert (x is None) == (y is None)
                assert x is None or np.asarray(x).tobytes() == np.asarray(y).tobytes(), name
            n += 1
    assert n > 2000
    assert ref.spikes_total == fast.spikes_total > 0
