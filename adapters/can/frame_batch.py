"""Vectorised decoding of a batch of CAN frames (arrays of ids, data, lengths, times) into the
samples of one node (numpy).

Same rules, reasons and results as ``hydrotwin.adapters.can.assembler.SampleAssembler`` fed the same frames and
flushed at the end (tests check that); meant for replaying long recordings quickly.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from hydrotwin.twin.sample import SENSORS, Sample

from hydrotwin.adapters.can.assembler import _KIND_NAMES, _RESERVED, KIND_D, KIND_M, KIND_P
from hydrotwin.adapters.can.layout import LAYOUT, NODE_MAX, NODE_MIN, SENSOR_SIGNALS, TWIN_STATE, BASE_IDS

# bits of the optional ``flags`` array of decode_frame_batch
FLAG_EXTENDED, FLAG_REMOTE, FLAG_ERROR, FLAG_FD = 1, 2, 4, 8


@dataclass
class BatchSamples:
    """Samples as columns: ``values[name]`` for each name of ``hydrotwin.twin.sample.SENSORS``."""

    t_s: np.ndarray
    seq: np.ndarray
    fault: np.ndarray
    values: dict[str, np.ndarray]
    actuator: str
    rejects: Counter = field(default_factory=Counter)

    def __len__(self) -> int:
        return len(self.t_s)

    def to_samples(self) -> list[Sample]:
        cols = [self.values[n].tolist() for n in SENSORS]
        return [Sample(t, s, *vals, f, self.actuator) for t, s, f, *vals in
                zip(self.t_s.tolist(), self.seq.tolist(), self.fault.tolist(), *cols)]


def flags_of(msgs) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(ids, data[N,8], dlc, timestamps, flags) arrays from ``can.Message``s (data zero-padded)."""
    n = len(msgs)
    ids = np.empty(n, np.int64)
    dlc = np.empty(n, np.int64)
    ts = np.empty(n, np.float64)
    fl = np.zeros(n, np.uint8)
    buf = bytearray(8 * n)
    for i, m in enumerate(msgs):
        ids[i] = m.arbitration_id
        d = m.data
        k = min(len(d), 8)
        dlc[i] = m.dlc if m.is_remote_frame else (len(d) if m.dlc == len(d) else -1)
        buf[8 * i: 8 * i + k] = d[:k]
        ts[i] = m.timestamp
        fl[i] = ((FLAG_EXTENDED if m.is_extended_id else 0) | (FLAG_REMOTE if m.is_remote_frame else 0)
                 | (FLAG_ERROR if m.is_error_frame else 0) | (FLAG_FD if m.is_fd else 0))
    return ids, np.frombuffer(bytes(buf), np.uint8).reshape(n, 8), dlc, ts, fl


def _raw(data: np.ndarray, s) -> np.ndarray:
    b = s.byte
    if s.length == 8:
        r = data[:, b].astype(np.int64)
    elif s.length == 16:
        r = data[:, b].astype(np.int64) | (data[:, b + 1].astype(np.int64) << 8)
    else:
        r = (data[:, b].astype(np.int64) | (data[:, b + 1].astype(np.int64) << 8)
             | (data[:, b + 2].astype(np.int64) << 16) | (data[:, b + 3].astype(np.int64) << 24))
    if s.signed:
        r = np.where(r >= (1 << (s.length - 1)), r - (1 << s.length), r)
    return r


def _sensors(kind: int, data: np.ndarray, rej: Counter, skip: int = 0) -> tuple[list[np.ndarray], np.ndarray]:
    """SI values (NaN where faulty/out of range) and Sample.fault bits of frames of ``kind``;
    the first ``skip`` rows were counted in ``rej`` before (rows carried over from a cut)."""
    name = _KIND_NAMES[kind]
    lay = LAYOUT[name]
    status = _raw(data, lay.sig("status"))
    rej["status_reserved"] += int(np.count_nonzero(status[skip:] & _RESERVED[kind]))
    fault = np.zeros(len(data), np.int64)
    vals = []
    from hydrotwin.twin.sample import SENSOR_BITS
    for sig_name, (fname, bit) in SENSOR_SIGNALS[name].items():
        s = lay.sig(sig_name)
        r = _raw(data, s)
        flagged = (status & (1 << bit)) != 0 if bit is not None else np.zeros(len(r), bool)
        oor = ~flagged & ((r < s.raw_min) | (r > s.raw_max))
        rej["fault_bit"] += int(np.count_nonzero(flagged[skip:]))
        rej["out_of_range"] += int(np.count_nonzero(oor[skip:]))
        bad = flagged | oor
        v = r * (s.scale * s.si) + s.offset * s.si
        v[bad] = np.nan
        fault[bad] |= SENSOR_BITS[fname]
        vals.append(v)
    return vals, fault


_NO_ROWS = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0), np.zeros((0, 8), np.uint8))
# the contract's base ids by id >> 7 (ids 0..0x7FF): np.isin's sort costs ~0.4 ms a batch
_IS_BASE = np.zeros(16, bool)
_IS_BASE[[b >> 7 for b in BASE_IDS if 0 <= b <= 0x7FF]] = True
# kind of each base id by id >> 7 (-1: not a sensor frame)
_KIND_OF = np.full(16, -1, np.int64)
for _k, _name in enumerate(_KIND_NAMES):
    _KIND_OF[LAYOUT[_name].base_id >> 7] = _k


class FrameBatchDecoder:
    """The samples of one node from a frame stream fed in blocks cut anywhere.

    ``feed`` each batch of frames in order, then ``finish``: the samples of all the calls, one
    after the other, and their rejects summed, are those of one ``decode_frame_batch`` over the
    whole stream (tests check that for random cuts). What crosses a cut: the running maximum of
    the time (for ``time_backwards``), the last seq of each stream (for repeats and skips), a
    HYD_PRESSURE frame still waiting for its HYD_MOTION, and the latest HYD_DRIVE frames the
    next samples take their drive readings from. Replay reads long recordings this way, so its
    memory does not grow with the recording's length.
    """

    def __init__(self, node: int, drive_max_age_s: float = 0.05) -> None:
        if not (NODE_MIN <= node <= NODE_MAX):
            raise ValueError(f"CAN node id {node} outside {NODE_MIN}..{NODE_MAX}")
        self.node = node
        self.drive_max_age_s = drive_max_age_s
        self._t_max = -np.inf
        self._last_seq: list[int | None] = [None] * len(_KIND_NAMES)
        self._carry = _NO_ROWS  # (kind, seq, t, data) of rows carried over the last cut
        self._carried_drives = 0

    def finish(self) -> BatchSamples:
        """The samples still held (a HYD_PRESSURE frame whose HYD_MOTION never came)."""
        return self.feed(np.zeros(0, np.int64), np.zeros((0, 8), np.uint8), np.zeros(0, np.int64),
                         np.zeros(0), final=True)

    def feed(self, ids, data, dlc, timestamps, flags=None, final: bool = False) -> BatchSamples:
        """Decode N frames (``ids`` [N], ``data`` uint8 [N,8] zero-padded, ``dlc`` [N] data
        length, ``timestamps`` [N] s, ``flags`` [N] OR of FLAG_* or None); ``final``: nothing
        follows, so nothing is held for the next batch."""
        node = self.node
        ids = np.asarray(ids, np.int64)
        n = len(ids)
        data = np.asarray(data, np.uint8).reshape(n, 8)
        dlc = np.asarray(dlc, np.int64)
        ts = np.asarray(timestamps, np.float64)
        fl = np.zeros(n, np.uint8) if flags is None else np.asarray(flags, np.uint8)
        rej: Counter = Counter()

        rest = np.ones(n, bool)
        for bit, reason in ((FLAG_ERROR, "error_frame"), (FLAG_REMOTE, "remote_frame"),
                            (FLAG_FD, "fd_frame"), (FLAG_EXTENDED, "extended_id")):
            hit = rest & ((fl & bit) != 0)
            rej[reason] += int(np.count_nonzero(hit))
            rest &= ~hit
        base = ids & ~0x7F
        nid = ids & 0x7F
        std = (ids >= 0) & (ids <= 0x7FF)
        contract = std & _IS_BASE[(ids >> 7) & 0xF] & (nid >= NODE_MIN)
        rej["unknown_id"] += int(np.count_nonzero(rest & ~contract))
        rest &= contract
        other = rest & (nid != node)
        rej["other_node"] += int(np.count_nonzero(other))
        rest &= ~other
        ts_hit = rest & (base == LAYOUT[TWIN_STATE].base_id)
        rej["twin_state"] += int(np.count_nonzero(ts_hit))
        rest &= ~ts_hit
        wl = rest & (dlc != 8)
        rej["wrong_length"] += int(np.count_nonzero(wl))
        rest &= ~wl
        bt = rest & ~np.isfinite(ts)
        rej["bad_time"] += int(np.count_nonzero(bt))
        rest &= ~bt

        idx = np.flatnonzero(rest)
        every = len(idx) == n  # all frames go on (one node's plain frames): no copies
        kind = _KIND_OF[(ids >> 7) & 0xF] if every else _KIND_OF[(ids[idx] >> 7) & 0xF]
        t = ts if every else ts[idx]
        if len(t):
            # a frame earlier than one before it takes that one's time (the running maximum)
            cm = np.maximum(np.maximum.accumulate(t), self._t_max)
            rej["time_backwards"] += int(np.count_nonzero(t < np.r_[self._t_max, cm[:-1]]))
            t = cm
            self._t_max = float(cm[-1])
        d = data if every else data[idx]

        # seq per stream
        keep = np.ones(len(idx), bool)
        seq = np.zeros(len(idx), np.int64)
        for k, name in enumerate(_KIND_NAMES):
            rows = np.flatnonzero(kind == k)
            s = _raw(d[rows], LAYOUT[name].sig("seq"))
            seq[rows] = s
            if not len(s):
                continue
            last = self._last_seq[k]
            if last is None:
                cur, prev, tgt = s[1:], s[:-1], rows[1:]
            else:
                cur, prev, tgt = s, np.r_[last, s[:-1]], rows
            gap = (cur - prev) & 0xFF
            keep[tgt[gap == 0]] = False
            rej["seq_repeat"] += int(np.count_nonzero(gap == 0))
            rej["seq_skip"] += int((gap[gap > 1] - 1).sum())
            self._last_seq[k] = int(s[-1])
        kept = np.flatnonzero(keep)
        ck, cs, ct, cd = self._carry
        kind, seq, t, d = (np.r_[ck, kind[kept]], np.r_[cs, seq[kept]], np.r_[ct, t[kept]],
                           np.concatenate([cd, d[kept]]))

        # drive stream (drives carried over were counted in the batch they came in)
        drows = np.flatnonzero(kind == KIND_D)
        dvals, dfault = _sensors(KIND_D, d[drows], rej, skip=self._carried_drives)
        # pressure/motion stream in order
        pm = np.flatnonzero(kind != KIND_D)
        held = -1
        if not final and len(pm) and kind[pm[-1]] == KIND_P:
            held, pm = int(pm[-1]), pm[:-1]  # its HYD_MOTION may open the next batch
        pk, ps = kind[pm], seq[pm]
        pair = np.zeros(len(pm), bool)
        if len(pm) > 1:
            pair[:-1] = (pk[:-1] == KIND_P) & (pk[1:] == KIND_M) & (ps[:-1] == ps[1:])
        paired_m = np.zeros(len(pm), bool)
        paired_m[1:] = pair[:-1]
        # one sample per P row, plus one per M row not paired
        srow = np.flatnonzero((pk == KIND_P) | ~paired_m)   # indices into pm
        ns = len(srow)
        is_p = pk[srow] == KIND_P
        has_m = np.where(is_p, pair[srow], True)
        m_of = np.where(is_p, srow + 1, srow)                 # index into pm of the motion row
        rej["half_sample"] += int(np.count_nonzero(~is_p) + np.count_nonzero(~has_m))

        out: dict[str, np.ndarray] = {name: np.full(ns, np.nan) for name in SENSORS}
        fault = np.zeros(ns, np.int64)
        prow = pm[srow[is_p]]
        pvals, pfault = _sensors(KIND_P, d[prow], rej)
        for (_, (fname, _)), v in zip(SENSOR_SIGNALS[_KIND_NAMES[KIND_P]].items(), pvals):
            out[fname][is_p] = v
        fault[is_p] |= pfault
        mrow = pm[m_of[has_m]]
        mvals, mfault = _sensors(KIND_M, d[mrow], rej)
        for (_, (fname, _)), v in zip(SENSOR_SIGNALS[_KIND_NAMES[KIND_M]].items(), mvals):
            out[fname][has_m] = v
        fault[has_m] |= mfault

        first = pm[srow]                                       # row of each sample's first frame
        st = t[first]
        sseq = seq[first]
        di = np.searchsorted(drows, first) - 1                  # latest drive before the first frame
        missing = di < 0
        dsafe = np.where(missing, 0, di)
        stale = ~missing & (st - (t[drows][dsafe] if len(drows) else st) > self.drive_max_age_s)
        rej["drive_missing"] += int(np.count_nonzero(missing))
        rej["drive_stale"] += int(np.count_nonzero(stale))
        ok = ~missing & ~stale
        for (_, (fname, _)), v in zip(SENSOR_SIGNALS[_KIND_NAMES[KIND_D]].items(), dvals):
            if len(drows):
                out[fname][ok] = v[dsafe[ok]]
        if len(drows):
            fault[ok] |= dfault[dsafe[ok]]

        # what the next batch needs: the held frame, the drive before it, the latest drive
        if final:
            carry = np.zeros(0, np.int64)
        elif held >= 0:
            before, after = drows[drows < held], drows[drows > held]
            carry = np.r_[before[-1:], held, after[-1:]]
        else:
            carry = drows[-1:]
        self._carry = (kind[carry], seq[carry], t[carry], d[carry])
        self._carried_drives = int(np.count_nonzero(kind[carry] == KIND_D))
        rej = Counter({k: v for k, v in rej.items() if v})
        return BatchSamples(st, sseq, fault, out, f"node{node}", rej)


def decode_frame_batch(ids, data, dlc, timestamps, node: int, flags=None,
                 drive_max_age_s: float = 0.05) -> BatchSamples:
    """Decode N frames (``ids`` [N], ``data`` uint8 [N,8] zero-padded, ``dlc`` [N] data length,
    ``timestamps`` [N] s, ``flags`` [N] OR of FLAG_* or None) into the samples of ``node``."""
    return FrameBatchDecoder(node, drive_max_age_s).feed(ids, data, dlc, timestamps, flags, final=True)
