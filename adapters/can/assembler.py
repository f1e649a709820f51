"""Build Samples of one actuator node from its CAN frames (streaming, one frame at a time).

Rules (``decode_frame_batch`` in ``frame_batch`` follows the same ones, vectorised):

- Frames are checked in this order; the first reason that applies is counted in ``rejects`` and
  the frame is dropped: ``error_frame``, ``remote_frame``, ``fd_frame``, ``extended_id``,
  ``unknown_id`` (not an id of the contract), ``other_node`` (a contract id of another node),
  ``twin_state`` (a TWIN_STATE frame: the twin's own output), ``wrong_length`` (not 8 bytes),
  ``bad_time`` (a NaN or infinite receive time: a damaged record; one would poison every later
  clamped time).
- ``time_backwards``: a frame older than the newest frame seen so far is counted and kept, with
  its time clamped to the newest time (samples stay in time order).
- Each of the three streams (pressure, motion, drive) has its own 8-bit seq: a seq equal to the
  previous one of its stream is ``seq_repeat`` (frame dropped, a duplicate); a jump of k > 1
  counts k-1 ``seq_skip`` (the number of frames lost) and the frame is kept.
- A sensor whose status bit is set counts ``fault_bit``; a raw value outside the DBC physical
  range counts ``out_of_range``; either way that sensor is NaN and its ``SENSOR_BITS`` bit is set
  in ``Sample.fault``. Status bits the DBC does not define count ``status_reserved`` (ignored).
- A sample is a HYD_PRESSURE frame followed, as the next pressure/motion frame of this node, by the
  HYD_MOTION frame with the same seq (the sender sends pressure first). A pressure frame not so
  followed, or a motion frame not so preceded, still gives a sample with what arrived, the other
  half NaN without a fault bit, counted ``half_sample`` (decision: emit rather than drop; the
  estimator treats NaN as a missing measurement).
- The latest HYD_DRIVE received before a sample's first frame is held and copied into the sample
  (its fault bits too) while it is at most ``drive_max_age_s`` older than the sample; before the first one the drive fields are NaN
  (``drive_missing`` per sample), later when too old NaN as well (``drive_stale`` per sample).
- ``Sample.t_s`` is the (clamped) receive timestamp of the pressure frame (of the motion frame for
  a motion-only half); ``Sample.seq`` is the 8-bit wire seq; ``Sample.actuator`` is ``node<n>``.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterable, Iterator
from typing import TYPE_CHECKING

from hydrotwin.twin.sample import SENSOR_BITS, Sample

from hydrotwin.adapters.can.layout import DRIVE, LAYOUT, MOTION, NODE_MAX, NODE_MIN, PRESSURE, SENSOR_SIGNALS, TWIN_STATE, classify_id

if TYPE_CHECKING:  # the messages' type only: a .log replay decodes arrays, never imports python-can
    import can

NAN = math.nan
_EMPTY: tuple = ()

# reason names (stable strings)
REASONS = ("error_frame", "remote_frame", "fd_frame", "extended_id", "unknown_id", "other_node",
           "twin_state", "wrong_length", "bad_time", "time_backwards", "seq_repeat", "seq_skip", "fault_bit",
           "out_of_range", "status_reserved", "half_sample", "drive_missing", "drive_stale")

KIND_P, KIND_M, KIND_D = 0, 1, 2
_KIND_NAMES = (PRESSURE, MOTION, DRIVE)


def sensor_table(name: str) -> tuple[tuple[int, float, float, int, int, int, int], ...]:
    """Per sensor signal of message ``name``: (position in the raw tuple, SI factor per raw count,
    SI offset, raw_min, raw_max, status mask (0 if none), Sample.fault bit)."""
    lay = LAYOUT[name]
    rows = []
    for sig_name, (field, bit) in SENSOR_SIGNALS[name].items():
        i = lay.index[sig_name]
        s = lay.signals[i]
        rows.append((i, s.scale * s.si, s.offset * s.si, s.raw_min, s.raw_max,
                     0 if bit is None else 1 << bit, SENSOR_BITS[field]))
    return tuple(rows)


def status_defined(name: str) -> int:
    return sum(1 << b for _, b in SENSOR_SIGNALS[name].values() if b is not None)


_TABLES = tuple(sensor_table(n) for n in _KIND_NAMES)
_FMTS = tuple(LAYOUT[n].fmt for n in _KIND_NAMES)
_SEQ_POS = tuple(LAYOUT[n].index["seq"] for n in _KIND_NAMES)
_STATUS_POS = tuple(LAYOUT[n].index["status"] for n in _KIND_NAMES)
_RESERVED = tuple(0xFF & ~status_defined(n) for n in _KIND_NAMES)


class SampleAssembler:
    """Feed ``can.Message``s of a bus or recording; get ``Sample``s of node ``node`` (SI units)."""

    def __init__(self, node: int, drive_max_age_s: float = 0.05) -> None:
        if not (NODE_MIN <= node <= NODE_MAX):
            raise ValueError(f"CAN node id {node} outside {NODE_MIN}..{NODE_MAX}")
        self.node = node
        self.actuator = f"node{node}"
        self.drive_max_age_s = drive_max_age_s
        self.rejects: Counter[str] = Counter()
        self.frames = 0          # frames fed
        self.samples = 0         # samples emitted
        self._kinds = {LAYOUT[n].frame_id(node): k for k, n in enumerate(_KIND_NAMES)}
        self._last_t = -math.inf
        self._last_seq: list[int | None] = [None, None, None]
        self._pending: tuple | None = None   # pressure half waiting for its motion frame
        self._drive: tuple | None = None     # (t, t_oil, n, tq, fault)

    # -- frame checks -------------------------------------------------------------------------
    def _kind(self, msg: can.Message) -> int | None:
        rej = self.rejects
        if msg.is_error_frame:
            rej["error_frame"] += 1
        elif msg.is_remote_frame:
            rej["remote_frame"] += 1
        elif msg.is_fd:
            rej["fd_frame"] += 1
        elif msg.is_extended_id:
            rej["extended_id"] += 1
        else:
            c = classify_id(msg.arbitration_id)
            if c is None:
                rej["unknown_id"] += 1
            elif c[1] != self.node:
                rej["other_node"] += 1
            elif c[0] == TWIN_STATE:
                rej["twin_state"] += 1
        return None

    def _values(self, kind: int, raws: tuple) -> tuple[list[float], int]:
        status = raws[_STATUS_POS[kind]]
        if not status:  # fast path: no fault bits
            vals = []
            fault = 0
            for i, k, off, rmin, rmax, _smask, fbit in _TABLES[kind]:
                r = raws[i]
                if rmin <= r <= rmax:
                    vals.append(r * k + off)
                else:
                    self.rejects["out_of_range"] += 1
                    vals.append(NAN)
                    fault |= fbit
            return vals, fault
        rej = self.rejects
        if status & _RESERVED[kind]:
            rej["status_reserved"] += 1
        vals = []
        fault = 0
        for i, k, off, rmin, rmax, smask, fbit in _TABLES[kind]:
            r = raws[i]
            if status & smask:
                rej["fault_bit"] += 1
                vals.append(NAN)
                fault |= fbit
            elif r < rmin or r > rmax:
                rej["out_of_range"] += 1
                vals.append(NAN)
                fault |= fbit
            else:
                vals.append(r * k + off)
        return vals, fault

    def _make(self, t: float, seq: int, p, m, fault: int, d: tuple | None) -> Sample:
        if d is None:
            self.rejects["drive_missing"] += 1
            dv = (NAN, NAN, NAN)
        elif t - d[0] > self.drive_max_age_s:
            self.rejects["drive_stale"] += 1
            dv = (NAN, NAN, NAN)
        else:
            dv = d[1:4]
            fault |= d[4]
        if p is None:
            p = (NAN, NAN, NAN)
            self.rejects["half_sample"] += 1
        if m is None:
            m = (NAN, NAN, NAN)
            self.rejects["half_sample"] += 1
        self.samples += 1
        return Sample(t, seq, p[0], p[1], p[2], m[0], m[1], m[2], dv[0], dv[1], dv[2], fault, self.actuator)

    # -- public -------------------------------------------------------------------------------
    def feed(self, msg: can.Message) -> list[Sample] | tuple:
        """Take one frame; return the samples it completes (usually none or one)."""
        self.frames += 1
        kind = self._kinds.get(msg.arbitration_id)
        if (kind is None or msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame
                or msg.is_fd):
            self._kind(msg)
            return _EMPTY
        data = msg.data
        if len(data) != 8 or msg.dlc != 8:
            self.rejects["wrong_length"] += 1
            return _EMPTY
        t = msg.timestamp
        if not math.isfinite(t):
            self.rejects["bad_time"] += 1
            return _EMPTY
        if t < self._last_t:
            self.rejects["time_backwards"] += 1
            t = self._last_t
        else:
            self._last_t = t
        raws = _FMTS[kind].unpack_from(data)
        seq = raws[_SEQ_POS[kind]]
        last = self._last_seq[kind]
        if last is not None:
            gap = (seq - last) & 0xFF
            if gap == 0:
                self.rejects["seq_repeat"] += 1
                return _EMPTY
            if gap > 1:
                self.rejects["seq_skip"] += gap - 1
        self._last_seq[kind] = seq
        vals, fault = self._values(kind, raws)
        if kind == KIND_D:
            self._drive = (t, vals[0], vals[1], vals[2], fault)
            return _EMPTY
        pend = self._pending
        if kind == KIND_P:
            self._pending = (t, seq, vals, fault, self._drive)
            if pend is not None:
                return [self._make(pend[0], pend[1], pend[2], None, pend[3], pend[4])]
            return _EMPTY
        # motion
        self._pending = None
        if pend is not None and pend[1] == seq:
            return [self._make(pend[0], seq, pend[2], vals, pend[3] | fault, pend[4])]
        out = []
        if pend is not None:
            out.append(self._make(pend[0], pend[1], pend[2], None, pend[3], pend[4]))
        out.append(self._make(t, seq, None, vals, fault, self._drive))
        return out

    def flush(self) -> list[Sample]:
        """Samples still pending (a pressure half at the end of the input)."""
        pend, self._pending = self._pending, None
        if pend is None:
            return []
        return [self._make(pend[0], pend[1], pend[2], None, pend[3], pend[4])]

    def feed_all(self, msgs: Iterable[can.Message]) -> Iterator[Sample]:
        """Samples of all ``msgs``, flushed at the end."""
        feed = self.feed
        for msg in msgs:
            out = feed(msg)
            if out:
                yield from out
        yield from self.flush()
