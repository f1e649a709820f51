"""Block means against an independent reference: numpy's ``nanmedian`` and ``nanmean`` per block.

The robust mean of ``twin/blocks.py``: per block and channel the median, the MAD (times 1.4826)
with the channel's floor under it, readings beyond ``spike_sigma`` of that scale from the
median dropped (and counted), the mean of the rest. Random noisy readings (never repeating,
so nothing is stuck) with missing readings and spikes of every size, fed in random chunks.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from hydrotwin.twin.blocks import N_CH, BlockBuilder, BlockConfig


def _reference(v: np.ndarray, cfg: BlockConfig):
    g = v.reshape(-1, cfg.block_samples, N_CH)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # "All-NaN slice": NaN is the answer
        med = np.nanmedian(g, axis=1)
        mad = np.nanmedian(np.abs(g - med[:, None, :]), axis=1) * 1.4826
    scale = np.fmax(mad, np.asarray(cfg.spike_floor))
    spike = np.abs(g - med[:, None, :]) > cfg.spike_sigma * scale[:, None, :]
    kept = np.where(spike, np.nan, g)
    cnt = (~np.isnan(kept)).sum(axis=1)
    with np.errstate(all="ignore"):
        mean = np.where(cnt > 0, np.nansum(kept, axis=1) / np.maximum(cnt, 1), np.nan)
    return mean, cnt, spike.sum(axis=(1, 2))


@pytest.mark.parametrize("seed", range(6))
def test_block_means_equal_numpy_nanmedian_reference(seed):
    rng = np.random.default_rng(seed)
    cfg = BlockConfig()
    nb = 300
    n = nb * cfg.block_samples
    floor = np.asarray(cfg.spike_floor)
    level = np.array([180e5, 18e5, 0.0, 0.2, 7.5e-4, 0.01, 45.0, 157.0, 104.0])
    # noise from a tenth to three times the floor: some blocks' MAD is above it, some below
    noise = floor * rng.choice([0.1, 0.5, 1.0, 3.0], size=(nb, 1, N_CH))
    v = (level + noise * rng.standard_normal((nb, cfg.block_samples, N_CH))).reshape(n, N_CH)
    hit = rng.random((n, N_CH)) < 0.01  # spikes of 2 to 40 floors
    v[hit] += (floor * rng.uniform(2, 40, (n, N_CH)) * rng.choice([-1, 1], (n, N_CH)))[hit]
    v[rng.random((n, N_CH)) < 0.03] = np.nan  # missing readings
    v[np.arange(n) // cfg.block_samples == 7, 2] = np.nan  # a block with no reading of a channel
    b = BlockBuilder(cfg)
    cuts = np.sort(rng.integers(0, n, 40))
    blocks = []
    for lo, hi in zip(np.r_[0, cuts], np.r_[cuts, n]):
        blocks += b.feed(np.arange(lo, hi), np.arange(lo, hi) * 1e-3, v[lo:hi])
    blocks += b.flush()
    assert len(blocks) == nb
    assert not any(bl.stuck_any.any() or bl.dropped.any() for bl in blocks)
    mean, cnt, spikes = _reference(v, cfg)
    got_mean = np.array([bl.mean for bl in blocks])
    np.testing.assert_array_equal(np.array([bl.count for bl in blocks]), cnt)
    np.testing.assert_array_equal([bl.spikes for bl in blocks], spikes)
    np.testing.assert_allclose(got_mean, mean, rtol=1e-12, atol=0, equal_nan=True)
    assert spikes.sum() > 50 and (spikes == 0).sum() > 50  # both kinds of block were met


@pytest.mark.parametrize("seed", range(3))
def test_a_channels_offset_is_the_mean_time_of_its_readings_less_the_blocks(seed):
    """Lost frames (a channel's reading missing from a sample that came) and lost samples (none
    of it came): each channel's ``t_offset_s`` is the mean time of the readings its mean is
    made of, less ``t_mid_s``; a block where every channel was read on every sample has None."""
    rng = np.random.default_rng(100 + seed)
    cfg = BlockConfig()
    nb = 200
    n = nb * cfg.block_samples
    v = 1.0 + 0.01 * rng.standard_normal((n, N_CH)) * np.asarray(cfg.spike_floor)
    lost = rng.random((n, N_CH)) < 0.1
    lost[: 50 * cfg.block_samples] = False  # the first 50 blocks: every reading came
    v[lost] = np.nan
    seq = np.arange(n)
    came = np.ones(n, dtype=bool)
    came[60 * cfg.block_samples: 80 * cfg.block_samples] = rng.random(20 * cfg.block_samples) > 0.2
    t = seq * 1e-3
    b = BlockBuilder(cfg)
    blocks = b.feed(seq[came], t[came], v[came]) + b.flush()
    assert len(blocks) == nb
    for k, bl in enumerate(blocks):
        rows = np.flatnonzero(came & (seq // cfg.block_samples == k))
        assert bl.t_mid_s == pytest.approx(t[rows].mean(), abs=1e-12)
        read = ~np.isnan(v[rows])
        if k < 50:
            assert bl.t_offset_s is None
            continue
        if read.all():
            assert bl.t_offset_s is None
            continue
        want = [t[rows][read[:, c]].mean() - t[rows].mean() if read[:, c].any() else 0.0
                for c in range(N_CH)]
        np.testing.assert_allclose(bl.t_offset_s, want, rtol=0, atol=1e-12)
    assert sum(bl.t_offset_s is not None for bl in blocks) > 100
