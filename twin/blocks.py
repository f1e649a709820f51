"""Fast samples averaged into blocks: the rate the estimator runs at (multi-rate design).

The sensors stream at 1 kHz; leakage, payload and efficiencies change over seconds. A block
holds ``block_samples`` consecutive samples of one actuator (by sequence number, so lost samples
leave a gap instead of shifting later blocks) and carries, per sensor channel, a robust mean
(outliers beyond ``spike_sigma`` of the block median are dropped and counted), the number of
valid readings, and whether the channel is faulty: flagged by the sender (NaN / fault bit) or
stuck (unchanged for longer than its ``stuck_s``). Blocks are identical however the samples are
chunked on the way in, so a live run and a replay of its recording give the same blocks.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hydrotwin.twin.sample import SENSORS

N_CH = len(SENSORS)
CH = {name: i for i, name in enumerate(SENSORS)}


def nanmedian_axis1(a: np.ndarray) -> np.ndarray:
    """``np.nanmedian(a, axis=1)`` of a 3-d array, NaN where a column holds no number.

    numpy takes its masked-array path for axes shorter than 600, about 0.6 ms a call whatever
    the size: a live twin making one block per call spent most of its time there. Here: sort
    (NaN goes last), then the middle one or two of the k numbers; (a + b) * 0.5 is numpy's
    (a + b) / 2 to the last bit.
    """
    s = np.sort(a, axis=1)
    k = (~np.isnan(a)).sum(axis=1)  # 0..n, so k // 2 <= n - 1
    rows = np.arange(a.shape[0])[:, None]
    cols = np.arange(a.shape[2])[None, :]
    lo = s[rows, np.maximum((k - 1) // 2, 0), cols]
    hi = s[rows, k // 2, cols]
    return np.where(k > 0, (lo + hi) * 0.5, np.nan)


@dataclass(frozen=True)
class BlockConfig:
    block_samples: int = 20  # 20 ms at 1 kHz: the estimator runs at 50 Hz
    sample_period_s: float = 1e-3
    spike_sigma: float = 6.0
    # a reading unchanged for longer than this is stuck; 0 disables the check for a channel
    # (fast channels: 30 readings; drive channels at 100 Hz: 7 readings, so a 7 % chance of a
    # repeat at 0.25 rpm resolution still gives under one false "stuck" a day)
    stuck_s: tuple[float, ...] = (0.03, 0.03, 0.0, 0.03, 0.03, 0.0, 0.065, 0.065, 0.065)
    # a reading may legitimately repeat at the bottom of its range (a sensor clipped at 0)
    stuck_exempt: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -999.0, 0.0, 0.0)
    # noise floor per channel used for the spike test (SI), so a quiet sensor is not all spikes
    spike_floor: tuple[float, ...] = (2e5, 2e5, 2e5, 0.5e-3, 2e-5, 0.05, 0.5, 2.0, 2.0)


@dataclass
class Block:
    """One block of one actuator. Arrays are indexed by channel (``SENSORS`` order)."""

    t_s: float  # time of the last sample in the block
    t_mid_s: float  # mean time of its samples: the time the block means belong to
    first_seq: int  # unwrapped sequence number of the block's first slot
    expected: int  # samples the block should hold
    received: int  # samples it got
    mean: np.ndarray  # robust mean per channel, NaN where no valid reading
    count: np.ndarray  # valid readings per channel
    faulty: np.ndarray  # bool per channel: sender-flagged or stuck in this block (not: missing)
    stuck: np.ndarray  # bool per channel: stuck at the block's end
    spikes: int = 0


@dataclass
class BlockBuilder:
    """Feeds chunks of consecutive samples of one actuator, returns finished blocks."""

    config: BlockConfig = field(default_factory=BlockConfig)

    def __post_init__(self) -> None:
        self._buf_seq = np.empty(0, dtype=np.int64)
        self._buf_t = np.empty(0)
        self._buf_v = np.empty((0, N_CH))
        self._buf_f = np.empty((0, N_CH), dtype=bool)
        self._last_val = np.full(N_CH, np.nan)
        self._last_change_t = np.full(N_CH, -np.inf)
        self._spikes_total = 0

    @property
    def spikes_total(self) -> int:
        return self._spikes_total

    def feed(self, seq: np.ndarray, t_s: np.ndarray, values: np.ndarray,
             faulty: np.ndarray | None = None) -> list[Block]:
        """``seq`` unwrapped (monotonic) sample numbers, ``values`` (n, N_CH) SI, NaN = no
        reading; ``faulty`` (n, N_CH) sender fault bits. Returns the blocks completed."""
        values = np.asarray(values, dtype=float).reshape(-1, N_CH)
        # NaN alone is a missing reading (a lost frame); only the sender's bit says "faulty"
        if faulty is None:
            faulty = np.zeros(values.shape, dtype=bool)
        else:
            faulty = np.asarray(faulty, dtype=bool).reshape(-1, N_CH)
        self._buf_seq = np.concatenate([self._buf_seq, np.asarray(seq, dtype=np.int64)])
        self._buf_t = np.concatenate([self._buf_t, np.asarray(t_s, dtype=float)])
        self._buf_v = np.concatenate([self._buf_v, values])
        self._buf_f = np.concatenate([self._buf_f, faulty])
        if len(self._buf_seq) == 0:
            return []
        n = self.config.block_samples
        block_id = self._buf_seq // n
        # a block is complete once its last slot or a sample of a later block has arrived
        last_complete = block_id[-1] - (0 if self._buf_seq[-1] % n == n - 1 else 1)
        done = block_id <= last_complete
        if not done.any():
            return []
        k = int(np.count_nonzero(done))
        out = self._make_blocks(self._buf_seq[:k], self._buf_t[:k], self._buf_v[:k],
                                self._buf_f[:k])
        self._buf_seq, self._buf_t = self._buf_seq[k:], self._buf_t[k:]
        self._buf_v, self._buf_f = self._buf_v[k:], self._buf_f[k:]
        return out

    def flush(self) -> list[Block]:
        """Finish the partial block at the end of a stream."""
        if len(self._buf_seq) == 0:
            return []
        out = self._make_blocks(self._buf_seq, self._buf_t, self._buf_v, self._buf_f)
        self._buf_seq = np.empty(0, dtype=np.int64)
        self._buf_t = np.empty(0)
        self._buf_v = np.empty((0, N_CH))
        self._buf_f = np.empty((0, N_CH), dtype=bool)
        return out

    def _stuck_flags(self, t: np.ndarray, v: np.ndarray, f: np.ndarray) -> np.ndarray:
        """Per sample and channel: unchanged for longer than the channel's stuck time."""
        cfg = np.asarray(self.config.stuck_s)
        prev = np.concatenate([self._last_val[None, :], v[:-1]])
        exempt = v == np.asarray(self.config.stuck_exempt)[None, :]
        changed = ((v != prev) | exempt) & ~np.isnan(v)
        # time of the last change at or before each sample, carried across chunks
        idx = np.where(changed, np.arange(len(t))[:, None], -1)
        last_idx = np.maximum.accumulate(idx, axis=0)
        t_change = np.where(last_idx >= 0, t[np.maximum(last_idx, 0)], self._last_change_t[None, :])
        stuck = (cfg[None, :] > 0) & ((t[:, None] - t_change) > cfg[None, :]) & ~np.isnan(v)
        # remember for the next chunk
        last_row = np.where(np.isnan(v), -1, np.arange(len(t))[:, None]).max(axis=0)
        has = last_row >= 0
        self._last_val[has] = v[last_row[has], np.flatnonzero(has)]
        self._last_change_t = t_change[-1].copy()
        return stuck

    def _make_blocks(self, seq, t, v, f) -> list[Block]:
        """All blocks of a run of samples at once: scatter into (blocks, slots, channels)."""
        n = self.config.block_samples
        stuck = self._stuck_flags(t, v, f)
        bad = f | stuck
        bid = seq // n
        new = np.empty(len(bid), dtype=bool)  # first sample of each block (seq is increasing)
        new[0] = True
        np.not_equal(bid[1:], bid[:-1], out=new[1:])
        uniq, inv = bid[new], np.cumsum(new) - 1
        nb = len(uniq)
        grid = np.full((nb, n, N_CH), np.nan)
        grid[inv, seq % n] = np.where(bad, np.nan, v)
        med = nanmedian_axis1(grid)
        mad = nanmedian_axis1(np.abs(grid - med[:, None, :])) * 1.4826
        scale = np.fmax(mad, np.asarray(self.config.spike_floor))  # no MAD (no data): the floor
        spike = np.abs(grid - med[:, None, :]) > self.config.spike_sigma * scale[:, None, :]
        clean = np.where(spike, np.nan, grid)
        cnt = (~np.isnan(clean)).sum(axis=1)
        total = np.where(np.isnan(clean), 0.0, clean).sum(axis=1)  # np.nansum, without its overhead
        mean = np.where(cnt > 0, total / np.maximum(cnt, 1), np.nan)
        nsp = spike.sum(axis=(1, 2))
        self._spikes_total += int(nsp.sum())
        any_bad = np.zeros((nb, N_CH), dtype=bool)
        np.logical_or.at(any_bad, inv, bad)
        received = np.bincount(inv, minlength=nb)
        last = np.append(np.flatnonzero(new[1:]), len(seq) - 1)
        t_mid = np.bincount(inv, weights=t, minlength=nb) / received
        return [Block(t_s=float(t[last[i]]), t_mid_s=float(t_mid[i]), first_seq=int(uniq[i] * n), expected=n,
                      received=int(received[i]), mean=mean[i], count=cnt[i], faulty=any_bad[i],
                      stuck=stuck[last[i]], spikes=int(nsp[i])) for i in range(nb)]
