"""Fast samples averaged into blocks: the rate the estimator runs at (multi-rate design).

The sensors stream at 1 kHz; leakage, payload and efficiencies change over seconds. A block
holds ``block_samples`` consecutive samples of one actuator (by sequence number, so lost samples
leave a gap instead of shifting later blocks) and carries, per sensor channel, a robust mean
(outliers beyond ``spike_sigma`` of the block median are dropped and counted), the number of
valid readings, and whether the channel is faulty, and why:

- flagged by the sender (its fault bit: a status bit on CAN, out of range, a flag on Zenoh);
- stuck: the reading repeats exactly for longer than its noise allows. A healthy quantised
  reading repeats by chance, with the probability ``r`` that noise stays within one LSB (a
  governed drive's speed with +-0.5 rpm of noise at the DBC's 0.25 rpm repeats about one time in
  five). The channel's own repeat rate is learned as it streams (a prior, then changes per
  reading; a run already longer than ``stuck_s`` does not teach it), and a run of
  ``k`` equal readings is stuck only when ``r ** (k - 1)`` is below ``stuck_false_rate`` *and* it
  lasted longer than the channel's ``stuck_s``. So a value moving within a few LSB is alive, and
  a sensor that freezes is still caught within a few readings more than its noise allows;
- dropped out: no reading at all (no value, no fault bit) for ``dropout_samples`` consecutive
  received samples of a channel that has given readings before (a lost frame is not a dropout:
  ten lost drive frames in a row, at 10 % frame loss, is one in 1e10).

Blocks are identical however the samples are chunked on the way in, so a live run and a replay
of its recording give the same blocks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hydrotwin.twin import ekf_kernels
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
    # at a machine's own, lower rate a block grows to hold this many samples, but to no more
    # than grow_max_s, nor than the estimator's dp/dt window over its min_window_blocks (a
    # longer block stretches the window; adapters.can.machine_decoder.twin_config_for): 100 Hz:
    # 5 samples, 50 ms; 10 Hz: one sample, 100 ms. Each block costs the filter the same
    # whatever it holds (1 kHz: 20 ms blocks hold 20, unchanged)
    min_block_samples: int = 10
    grow_max_s: float = 0.1
    spike_sigma: float = 6.0
    # a reading unchanged for longer than this is stuck; 0 disables the check for a channel
    # (fast channels: 30 readings; drive channels at 100 Hz: 7 readings, so a 7 % chance of a
    # repeat at 0.25 rpm resolution still gives under one false "stuck" a day)
    stuck_s: tuple[float, ...] = (0.03, 0.03, 0.0, 0.03, 0.03, 0.0, 0.065, 0.065, 0.065)
    # a reading may legitimately repeat at the bottom of its range (a sensor clipped at 0)
    stuck_exempt: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -999.0, 0.0, 0.0)
    # noise floor per channel used for the spike test (SI), so a quiet sensor is not all spikes
    spike_floor: tuple[float, ...] = (2e5, 2e5, 2e5, 0.5e-3, 2e-5, 0.05, 0.5, 2.0, 2.0)
    # a run of equal readings must also be this improbable for healthy noise to be "stuck"
    # (1e-9 a reading: one false "stuck" in about 12 days of a 1 kHz channel)
    stuck_false_rate: float = 1e-9
    # a sensor's own reading period per channel: 1 kHz frames, HYD_DRIVE at 100 Hz (held in the
    # 1 kHz samples between its frames); samples further apart count one reading each
    reading_s: tuple[float, ...] = (1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 0.01, 0.01, 0.01)
    stuck_prior_repeat: float = 0.5  # the repeat rate assumed before the channel has taught it
    stuck_prior_readings: int = 20  # ... worth this many readings
    # received samples in a row without any reading (and no fault bit) that make a dropout
    dropout_samples: int = 100  # 0.1 s at 1 kHz; ten drive frames at 100 Hz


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
    faulty: np.ndarray  # bool per channel: sender-flagged, stuck or dropped out in this block
    stuck: np.ndarray  # bool per channel: stuck at the block's end
    spikes: int = 0
    # why a channel is faulty (bool per channel, None: not known, e.g. a hand-made block)
    flagged: np.ndarray | None = None  # the sender's fault bit on some sample of the block
    stuck_any: np.ndarray | None = None  # stuck on some sample of the block
    dropped: np.ndarray | None = None  # dropped out on some sample of the block
    # per channel: the mean time of its readings less ``t_mid_s``, s (None: every channel read
    # on every sample received, all 0). A channel that missed samples of the block (lost frames)
    # has its mean at the time of the readings it got: a piston at 270 mm/s whose block missed
    # three position readings at one end has its mean 0.4 mm from the block's mid-time position
    t_offset_s: np.ndarray | None = None


FAULT_CAUSES = ("flagged by the sender", "stuck", "dropped out")


def fault_cause(block: Block, i: int) -> str:
    """What made channel ``i`` of ``block`` faulty, in words (the sender's flag first: it knows)."""
    if block.flagged is None:
        return "stuck" if block.stuck[i] else FAULT_CAUSES[0]
    causes = [c for c, arr in zip(FAULT_CAUSES, (block.flagged, block.stuck_any, block.dropped))
              if arr is not None and arr[i]]
    return " and ".join(causes) if causes else "faulty"


@dataclass
class BlockBuilder:
    """Feeds chunks of consecutive samples of one actuator, returns finished blocks."""

    config: BlockConfig = field(default_factory=BlockConfig)
    # the per-sample loops' implementation (ekf_kernels.CHOICES): numba's compiled common case
    # (blocks_numba) with this module's numpy code for the rest, or numpy's alone
    kernels: str = "auto"

    def __post_init__(self) -> None:
        self._k = ekf_kernels.load_blocks(self.kernels)
        self._buf_seq = np.empty(0, dtype=np.int64)
        self._buf_t = np.empty(0)
        self._buf_v = np.empty((0, N_CH))
        self._buf_f = np.empty((0, N_CH), dtype=bool)
        self._last_val = np.full(N_CH, np.nan)
        self._last_change_t = np.full(N_CH, -np.inf)
        self._run_rows = np.zeros(N_CH, dtype=np.int64)  # reading rows in the current run
        c = self.config
        # the learned repeat rate, as changes over readings: counts since the start
        self._tot_changes = np.zeros(N_CH, dtype=np.int64)
        self._tot_rows = np.zeros(N_CH, dtype=np.int64)
        # samples per reading of each channel (1 where the samples are further apart)
        self._spr = np.maximum(1, np.round(np.asarray(c.reading_s) / c.sample_period_s)).astype(np.int64)
        stuck_s = np.asarray(c.stuck_s, dtype=float)
        self._stuck_after = np.where(stuck_s > 0, stuck_s, np.inf)  # 0: never stuck
        self._exempt = np.asarray(c.stuck_exempt, dtype=float)
        self._floor = np.asarray(c.spike_floor, dtype=float)
        self._log_rate = math.log(c.stuck_false_rate)
        self._miss = np.zeros(N_CH, dtype=np.int64)  # received samples since the last reading
        self._seen = np.zeros(N_CH, dtype=bool)  # the channel has given a reading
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

    def takes_whole(self, seq: np.ndarray) -> int:
        """The number of whole blocks ``seq`` (unwrapped, increasing) is exactly, with nothing
        buffered before it (what ``whole_blocks`` builds with other builders' blocks), else 0."""
        n = self.config.block_samples
        k = len(seq)
        if len(self._buf_seq) or not k or k % n or seq[0] % n or seq[-1] - seq[0] != k - 1:
            return 0
        return k // n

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

    def repeat_rate(self) -> np.ndarray:
        """The repeat rate per channel learned so far (prior included)."""
        c = self.config
        return 1.0 - ((1.0 - c.stuck_prior_repeat) * c.stuck_prior_readings + self._tot_changes) / (
            c.stuck_prior_readings + self._tot_rows / self._spr)

    def _make_blocks(self, seq, t, v, f) -> list[Block]:
        """All blocks of a run of samples at once: scatter into (blocks, slots, channels)."""
        n = self.config.block_samples
        bid = seq // n
        new = np.empty(len(bid), dtype=bool)  # first sample of each block (seq is increasing)
        new[0] = True
        np.not_equal(bid[1:], bid[:-1], out=new[1:])
        uniq, inv = bid[new], np.cumsum(new) - 1
        starts = np.flatnonzero(new)
        st = _gather_state([self])
        stuck = _stuck(self, st, t[None], v[None], starts, inv)[0]
        dropped = _dropout_flags(self.config, st, v[None], f[None])[0]
        _scatter_state([self], st)
        bad = f | stuck
        nb = len(uniq)
        if len(seq) == nb * n and seq[0] % n == 0 and seq[-1] - seq[0] == len(seq) - 1:
            # whole blocks, no sample lost (the common chunk): the rows are the grid in order
            grid = np.where(bad, np.nan, v).reshape(nb, n, N_CH)
        else:
            grid = np.full((nb, n, N_CH), np.nan)
            grid[inv, seq % n] = np.where(bad, np.nan, v)
        mean, cnt, nsp, missing = _means(self, grid)
        self._spikes_total += int(nsp.sum())
        # per block: why (three ORs over each block's samples; none set in the common chunk)
        if f.any() or stuck.any() or dropped.any():
            why = np.logical_or.reduceat(np.concatenate([f, stuck, dropped], axis=1), starts, axis=0)
        else:
            why = np.zeros((nb, 3 * N_CH), dtype=bool)
        received = np.bincount(inv, minlength=nb)
        last = np.append(np.flatnonzero(new[1:]), len(seq) - 1)
        t_mid = np.bincount(inv, weights=t, minlength=nb) / received
        offsets = _reading_offsets(self.config, seq, inv, nb, received, missing, cnt)
        return _blocks(n, t[last], t_mid, uniq * n, received, mean, cnt, stuck[last], nsp, why,
                       offsets)


# the builder's state carried from one chunk to the next, one array per channel each
_STATE = ("_last_val", "_last_change_t", "_run_rows", "_tot_changes", "_tot_rows", "_miss", "_seen")


def _gather_state(builders: list[BlockBuilder]) -> dict[str, np.ndarray]:
    """The builders' stuck and dropout state, each array [builders, channels] (one C call per
    array: np.stack costs a Python call a builder). The state functions replace these arrays,
    never write into them."""
    k = len(builders)
    return {name: np.concatenate([getattr(b, name) for b in builders]).reshape(k, N_CH)
            for name in _STATE}


def _scatter_state(builders: list[BlockBuilder], st: dict[str, np.ndarray]) -> None:
    """Each builder's state after: its rows of ``st``'s arrays (row iteration, not indexing)."""
    for b, rows in zip(builders, zip(*(list(st[name]) for name in _STATE))):
        b.__dict__.update(zip(_STATE, rows))


def whole_blocks(builders: list[BlockBuilder], seq: np.ndarray, t: np.ndarray, v: np.ndarray,
                 f: np.ndarray) -> list[list[Block]]:
    """The same number m of whole blocks for each of ``builders`` (one configuration, each with
    nothing buffered: ``takes_whole``) at once: ``seq`` [k, m n] unwrapped, each row m blocks'
    consecutive slots; ``t`` [k, m n]; ``v``, ``f`` [k, m n, channels]. The same blocks, and the
    same state after, as each builder's ``feed`` of its row (tests/test_feed_many.py): a live
    worker gets a message or a few of each actuator a drain, and builds all their blocks in
    one pass instead of one pass each."""
    b0 = builders[0]
    cfg = b0.config
    n = cfg.block_samples
    k, rows = seq.shape
    m = rows // n
    st = _gather_state(builders)
    starts = np.arange(m) * n
    stuck = _stuck(b0, st, t, v, starts, np.repeat(np.arange(m), n))
    dropped = _dropout_flags(cfg, st, v, f)
    _scatter_state(builders, st)
    nb = k * m
    grid = np.where(f | stuck, np.nan, v).reshape(nb, n, N_CH)
    mean, cnt, nsp, missing = _means(b0, grid)
    for b, sp in zip(builders, nsp.reshape(k, m).sum(axis=1).tolist()):
        b._spikes_total += sp
    if f.any() or stuck.any() or dropped.any():
        why = np.concatenate([f, stuck, dropped], axis=2).reshape(nb, n, 3 * N_CH).any(axis=1)
    else:
        why = np.zeros((nb, 3 * N_CH), dtype=bool)
    received = np.full(nb, n, dtype=np.int64)
    inv = np.repeat(np.arange(nb), n)
    # t's sum taken sample by sample, as np.bincount does in _make_blocks (a row's sum would
    # be numpy's pairwise one: another last bit)
    t_mid = np.bincount(inv, weights=t.ravel(), minlength=nb) / received
    offsets = _reading_offsets(cfg, seq.ravel(), inv, nb, received, missing, cnt)
    t_b, seq_b = t.reshape(nb, n), seq.reshape(nb, n)
    out = _blocks(n, t_b[:, -1], t_mid, seq_b[:, 0], received, mean, cnt,
                  stuck.reshape(nb, n, N_CH)[:, -1], nsp, why, offsets)
    return [out[i * m:(i + 1) * m] for i in range(k)]




def _blocks(n, t_last, t_mid, first_seq, received, mean, cnt, stuck_last, nsp, why,
            offsets) -> list[Block]:
    """Per block: Python numbers from one tolist each, array rows by iterating (no indexing)."""
    any_f, any_stuck, any_drop = why[:, :N_CH], why[:, N_CH:2 * N_CH], why[:, 2 * N_CH:]
    any_bad = any_f | any_stuck | any_drop
    return [Block(t_s=ts, t_mid_s=tm, first_seq=fs, expected=n, received=rc, mean=mn, count=ct,
                  faulty=fb, stuck=sk, spikes=sp, flagged=ff, stuck_any=sa, dropped=dr,
                  t_offset_s=to)
            for ts, tm, fs, rc, mn, ct, fb, sk, sp, ff, sa, dr, to in zip(
                t_last.tolist(), t_mid.tolist(), first_seq.tolist(), received.tolist(), mean,
                cnt, any_bad, stuck_last, nsp.tolist(), any_f, any_stuck, any_drop, offsets)]


# the state _stuck_flags carries (the rest of _STATE is _dropout_flags')
_STUCK_STATE = ("_last_val", "_last_change_t", "_run_rows", "_tot_changes", "_tot_rows")


def _stuck(b: BlockBuilder, st: dict[str, np.ndarray], t: np.ndarray, v: np.ndarray,
           starts: np.ndarray, block_of: np.ndarray) -> np.ndarray:
    """``_stuck_flags``, by ``b``'s compiled loop where no run is long enough to judge (no
    sample stuck: the state moves on), else by ``_stuck_flags`` itself."""
    if b._k is not None:
        state = (np.ascontiguousarray(st[name]) for name in _STUCK_STATE)
        long, *after = b._k.stuck_common(np.ascontiguousarray(t), np.ascontiguousarray(v),
                                         b._exempt, b._stuck_after, *state)
        if not long:
            st.update(zip(_STUCK_STATE, after))
            return np.zeros(v.shape, dtype=bool)
    return _stuck_flags(b, st, t, v, starts, block_of)


def _means(b: BlockBuilder, grid: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``_robust_means``, by ``b``'s compiled loop for the blocks where no spike is possible and
    by ``_robust_means`` for the others (each block's figures are its own)."""
    if b._k is None:
        return _robust_means(b.config, grid)
    mean, cnt, maybe, missing = b._k.robust_means_common(np.ascontiguousarray(grid), b._floor,
                                                         float(b.config.spike_sigma))
    nsp = np.zeros(len(grid), dtype=np.int64)
    idx = np.flatnonzero(maybe)
    if len(idx):
        mean[idx], cnt[idx], nsp[idx], missing[idx] = _robust_means(b.config, grid[idx])
    return mean, cnt, nsp, missing


def _stuck_flags(b: BlockBuilder, st: dict[str, np.ndarray], t: np.ndarray, v: np.ndarray,
                 starts: np.ndarray, block_of: np.ndarray) -> np.ndarray:
    """Per builder, sample and channel, for ``t`` [builders, rows] and ``v`` [builders, rows,
    channels]: an exact repeat run longer than the channel's stuck time and longer than its noise
    allows (see the module's docstring). ``st``: the builders' state (``_STATE``, a leading axis
    of builders), replaced by the state after; ``b``: one of the builders, for the
    configuration's constants; ``starts``, ``block_of``: the rows the blocks start at and each
    row's block (the same for every builder). A block is judged with the repeat rate learned
    before its first sample, so blocks do not depend on how samples are chunked."""
    c = b.config
    spr = b._spr
    a, r_n = t.shape
    reading = v == v
    prev = np.concatenate([st["_last_val"][:, None, :], v[:, :-1]], axis=1)
    changed = ((v != prev) | (v == b._exempt)) & reading
    # time of the last change at or before each sample, carried across chunks
    rows = np.arange(r_n)[None, :, None]
    last_idx = np.maximum.accumulate(np.where(changed, rows, -1), axis=1)
    has_change = last_idx >= 0
    t_change = np.where(has_change, t[np.arange(a)[:, None, None], last_idx], st["_last_change_t"][:, None, :])
    long = (t[:, :, None] - t_change) > b._stuck_after
    # reading rows in the current run (a 100 Hz drive frame is held over ten 1 kHz samples)
    nread = np.cumsum(reading, axis=1)
    # the repeat rate, learned from readings outside runs already longer than stuck_s
    # (integer counts: exact whatever the chunking): changes per reading
    any_long = bool(long.any())
    calm = reading & ~long if any_long else reading
    new_ch = calm & changed & (prev == prev)
    tot0_ch, tot0_rd = st["_tot_changes"], st["_tot_rows"]
    st["_tot_changes"] = tot0_ch + new_ch.sum(axis=1)
    st["_tot_rows"] = tot0_rd + calm.sum(axis=1)
    stuck = long & reading if any_long else np.zeros(v.shape, dtype=bool)
    if any_long and stuck.any():
        run_rows = np.where(has_change, nread - np.take_along_axis(nread, last_idx, axis=1) + 1,
                            nread + st["_run_rows"][:, None, :])
        b_ch, b_rd = tot0_ch[:, None, :], tot0_rd[:, None, :]  # counts before each block's first row
        if len(starts) > 1:  # running counts, only when a run is long enough to judge
            cum_ch, cum_rd = np.cumsum(new_ch, axis=1), np.cumsum(calm, axis=1)
            z = np.zeros((a, 1, N_CH), np.int64)
            b_ch = b_ch + np.concatenate([z, cum_ch[:, starts[1:] - 1]], axis=1)
            b_rd = b_rd + np.concatenate([z, cum_rd[:, starts[1:] - 1]], axis=1)
        r = 1.0 - ((1.0 - c.stuck_prior_repeat) * c.stuck_prior_readings + b_ch) / (
            c.stuck_prior_readings + b_rd / spr)
        limit = 1.0 + np.ceil(b._log_rate / np.log(np.clip(r, 1e-6, 1.0 - 1e-6)))
        run = (run_rows + spr - 1) // spr  # the sensor's own readings in the run
        stuck &= run >= limit[:, block_of]
    # remember for the next chunk (the run of the last row)
    li = last_idx[:, -1]
    n_last = nread[:, -1]
    st["_run_rows"] = np.where(li >= 0, n_last - np.take_along_axis(nread, li[:, None, :], axis=1)[:, 0] + 1,
                               n_last + st["_run_rows"])
    last_row = np.where(reading, rows, -1).max(axis=1)
    seen = np.take_along_axis(v, np.maximum(last_row, 0)[:, None, :], axis=1)[:, 0]
    st["_last_val"] = np.where(last_row >= 0, seen, st["_last_val"])
    st["_last_change_t"] = t_change[:, -1].copy()
    return stuck


def _dropout_flags(c: BlockConfig, st: dict[str, np.ndarray], v: np.ndarray,
                   f: np.ndarray) -> np.ndarray:
    """Per builder, sample and channel: ``dropout_samples`` received samples in a row without a
    reading or a fault bit, on a channel that gave readings before."""
    heard = ~np.isnan(v) | f
    if heard.all():  # the common case: every channel heard on every sample
        st["_miss"] = np.zeros_like(st["_miss"])
        st["_seen"] = np.ones_like(st["_seen"])
        return np.zeros(v.shape, dtype=bool)
    rows = np.arange(v.shape[1])[None, :, None]
    last = np.maximum.accumulate(np.where(heard, rows, -1), axis=1)
    seen = st["_seen"][:, None, :] | np.maximum.accumulate(heard, axis=1)
    since = np.where(last >= 0, rows - last, rows + 1 + st["_miss"][:, None, :])
    dropped = seen & (since >= c.dropout_samples) & (c.dropout_samples > 0)
    st["_miss"] = since[:, -1].copy()
    st["_seen"] = seen[:, -1].copy()
    return dropped


def _robust_means(c: BlockConfig, grid: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per block [blocks, slots, channels] and channel: the robust mean, the readings it took,
    the spikes dropped per block, and which readings are missing (NaN or a spike)."""
    med = nanmedian_axis1(grid)
    dev = np.abs(grid - med[:, None, :])
    # the MAD scale is never below the floor, so only a block with a reading beyond
    # spike_sigma floors of its median can hold a spike: the MAD (a second sort) is taken
    # for those blocks alone (about 1 in 100), with the same result for every block
    floor = np.asarray(c.spike_floor)
    sigma = c.spike_sigma
    maybe = np.flatnonzero((dev > sigma * floor).any(axis=(1, 2)))
    if len(maybe):
        spike = np.zeros(grid.shape, dtype=bool)
        d = dev[maybe]
        mad = nanmedian_axis1(d) * 1.4826
        scale = np.fmax(mad, floor)  # no MAD (no data): the floor
        spike[maybe] = d > sigma * scale[:, None, :]
        clean = np.where(spike, np.nan, grid)
        nsp = spike.sum(axis=(1, 2))
    else:
        clean = grid
        nsp = np.zeros(len(grid), dtype=np.int64)
    missing = np.isnan(clean)
    cnt = (~missing).sum(axis=1)
    total = np.where(missing, 0.0, clean).sum(axis=1)  # np.nansum, without its overhead
    mean = np.where(cnt > 0, total / np.maximum(cnt, 1), np.nan)
    return mean, cnt, nsp, missing


def _reading_offsets(c: BlockConfig, seq: np.ndarray, inv: np.ndarray, nb: int,
                     received: np.ndarray, missing: np.ndarray, cnt: np.ndarray) -> list:
    """Per block: each channel's mean reading time less the block's mean sample time (in
    slots of ``sample_period_s``), or None where every channel was read on every sample
    received (the common block: its means all belong to ``t_mid_s``)."""
    short = (cnt != received[:, None]).any(axis=1)
    if not short.any():
        return [None] * nb
    got = np.zeros(missing.shape[:2], dtype=bool)
    got[inv, seq % c.block_samples] = True
    idx = np.arange(missing.shape[1], dtype=float)[None, :]
    mid = (got * idx).sum(axis=1) / received
    read = ~missing
    at = (read * idx[:, :, None]).sum(axis=1) / np.maximum(cnt, 1)
    off = np.where(cnt > 0, at - mid[:, None], 0.0) * c.sample_period_s
    return [o if s else None for o, s in zip(off, short.tolist())]


def silent_block(t_s: float) -> Block:
    """The block of a silence: no sample received by ``t_s`` (the twin's ticks while an input is
    silent carry it, so its outputs keep their time base and say that nothing came)."""
    z = np.zeros(N_CH, dtype=bool)
    return Block(t_s=t_s, t_mid_s=t_s, first_seq=-1, expected=0, received=0,
                 mean=np.full(N_CH, np.nan), count=np.zeros(N_CH, dtype=np.int64), faulty=z,
                 stuck=z, flagged=z, stuck_any=z, dropped=z)
