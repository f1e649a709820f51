"""Decode what a source delivers into per-actuator sample columns for the twin.

One protocol, interchangeable implementations chosen by what the address carries:

- ``CanDecoder``: ``can.Message``s of any number of nodes -> ``SampleColumns`` per node, through
  one ``SampleAssembler`` per node id seen (frames of no node are counted, never a crash).
- ``ZenohDecoder``: Zenoh records -> ``SampleColumns`` per actuator key, through the JSON
  ``TelemetryDecoder``.
- ``CanArrayDecoder``: frame arrays (a candump ``.log`` read block by block) decoded per node
  with the vectorised ``frame_batch.FrameBatchDecoder`` (the replay fast path; same samples and
  rejects as above).

Each decoder keeps ``rejects`` (reason -> count) and ``frames`` (records taken in).
"""

from __future__ import annotations

from collections import Counter
from typing import Iterable

import numpy as np

from hydrotwin.twin.sample import SENSORS, Sample, SampleColumns, columns_from_samples, fault_bits  # noqa: F401 (re-exported)

from hydrotwin.adapters.can.assembler import SampleAssembler
from hydrotwin.adapters.can.frame_batch import (FLAG_ERROR, FLAG_EXTENDED, FLAG_FD, FLAG_REMOTE,
                                                 BatchSamples, FrameBatchDecoder)
from hydrotwin.adapters.can.layout import BASE_IDS, NODE_MAX, NODE_MIN

N_CH = len(SENSORS)
_FRAME_FLAGS = (("is_error_frame", "error_frame"), ("is_remote_frame", "remote_frame"),
                ("is_fd", "fd_frame"), ("is_extended_id", "extended_id"))
_FLAG_REASONS = ((FLAG_ERROR, "error_frame"), (FLAG_REMOTE, "remote_frame"), (FLAG_FD, "fd_frame"),
                 (FLAG_EXTENDED, "extended_id"))  # FrameBatchDecoder's order of the frame checks
_BASE_IDS = np.fromiter(BASE_IDS, np.int64)


def columns_from_batch(block: BatchSamples) -> SampleColumns:
    vals = np.column_stack([block.values[n] for n in SENSORS]) if len(block) else np.empty((0, N_CH))
    return SampleColumns(block.actuator, block.seq.astype(np.int64), block.t_s, vals,
                         fault_bits(block.fault), "seq")


class Batcher:
    """Collects decoded samples per actuator and hands them on as columns every ``n`` samples
    (the twin's blocks do not depend on the chunking, so this only saves per-sample overhead)."""

    def __init__(self, n: int = 20, clock: str = "sender") -> None:
        self.n = n
        self.clock = clock
        self._pending: dict[str, list[Sample]] = {}

    def add(self, samples: Iterable[Sample]) -> list[SampleColumns]:
        out = []
        for s in samples:
            lst = self._pending.setdefault(s.actuator, [])
            lst.append(s)
            if len(lst) >= self.n:
                out.append(columns_from_samples(s.actuator, lst, self.clock))
                self._pending[s.actuator] = []
        return out

    def drain(self) -> list[SampleColumns]:
        out = [columns_from_samples(a, lst, self.clock) for a, lst in self._pending.items() if lst]
        self._pending = {}
        return out


class ColumnBatcher:
    """``Batcher`` for decoders that give columns: joins each actuator's chunks, in order, into
    one of up to about ``n`` samples."""

    def __init__(self, n: int = 1000) -> None:
        self.n = n
        self._pending: dict[str, list[SampleColumns]] = {}
        self._count: dict[str, int] = {}

    def add(self, chunks: Iterable[SampleColumns]) -> list[SampleColumns]:
        out = []
        for c in chunks:
            self._pending.setdefault(c.actuator, []).append(c)
            k = self._count[c.actuator] = self._count.get(c.actuator, 0) + len(c)
            if k >= self.n:
                out.append(_join(self._pending.pop(c.actuator)))
                del self._count[c.actuator]
        return out

    def drain(self) -> list[SampleColumns]:
        out = [_join(parts) for parts in self._pending.values()]
        self._pending, self._count = {}, {}
        return out


def _join(parts: list[SampleColumns]) -> SampleColumns:
    if len(parts) == 1:
        return parts[0]
    a = parts[0]
    return SampleColumns(a.actuator, np.concatenate([p.seq for p in parts]),
                         np.concatenate([p.t_s for p in parts]),
                         np.concatenate([p.values for p in parts]),
                         np.concatenate([p.faulty for p in parts]), a.clock)


def _node_of(arbitration_id: int) -> int | None:
    base, node = arbitration_id & ~0x7F, arbitration_id & 0x7F
    if base in BASE_IDS and NODE_MIN <= node <= NODE_MAX and arbitration_id <= 0x7FF:
        return node
    return None


class CanDecoder:
    """Frames of a bus or recording, any nodes, into samples (one assembler per node)."""

    def __init__(self, nodes: Iterable[int] | None = None, drive_max_age_s: float = 0.05) -> None:
        self.only = set(nodes) if nodes else None
        self.drive_max_age_s = drive_max_age_s
        self.assemblers: dict[int, SampleAssembler] = {}
        self._rejects: Counter = Counter()
        self.frames = 0

    @property
    def rejects(self) -> Counter:
        total = Counter(self._rejects)
        for a in self.assemblers.values():
            total.update({k: v for k, v in a.rejects.items() if k != "other_node"})
        return total

    def feed(self, msg) -> list[Sample]:
        self.frames += 1
        # the assembler's order of frame checks: error, remote, FD, extended, then the id
        for flag, reason in _FRAME_FLAGS:
            if getattr(msg, flag):
                self._rejects[reason] += 1
                return []
        node = _node_of(msg.arbitration_id)
        if node is None:
            self._rejects["unknown_id"] += 1
            return []
        if self.only is not None and node not in self.only:
            self._rejects["other_node"] += 1
            return []
        a = self.assemblers.get(node)
        if a is None:
            a = self.assemblers[node] = SampleAssembler(node, self.drive_max_age_s)
        return list(a.feed(msg))

    def flush(self) -> list[Sample]:
        out: list[Sample] = []
        for a in self.assemblers.values():
            out += a.flush()
        return out


class ZenohDecoder:
    """Zenoh telemetry records into samples (actuator = machine/actuator of the key)."""

    def __init__(self) -> None:
        from hydrotwin.adapters.zenoh.telemetry import TelemetryDecoder

        self.inner = TelemetryDecoder()
        self.frames = 0

    @property
    def rejects(self) -> Counter:
        return Counter(self.inner.rejected)

    def feed(self, record) -> list[Sample]:
        self.frames += 1
        return self.inner.decode_record(record)

    def feed_columns(self, record) -> list[SampleColumns]:
        """``feed`` as columns (a batch message is decoded as a whole: see ``decode_columns``)."""
        self.frames += 1
        c = self.inner.decode_columns(record.key, record.payload)
        return [] if c is None else [c]

    def feed_columns_many(self, records) -> list[list[SampleColumns]]:
        """``feed_columns`` of each record (binary batches decoded together: ``decode_columns_many``)."""
        self.frames += len(records)
        return [[] if c is None else [c]
                for c in self.inner.decode_columns_many([(r.key, r.payload) for r in records])]

    def flush(self) -> list[Sample]:
        return []


class CanArrayDecoder:
    """Vectorised decode of frame arrays of any nodes, fed in blocks cut anywhere, into columns
    per node and the rejects: one ``frame_batch.FrameBatchDecoder`` per node id seen so far."""

    def __init__(self, nodes: Iterable[int] | None = None, drive_max_age_s: float = 0.05) -> None:
        self.nodes = set(nodes) if nodes else None
        self.drive_max_age_s = drive_max_age_s
        self._decoders: dict[int, FrameBatchDecoder] = {}

    def feed(self, ids, data, dlc, ts, flags=None) -> tuple[list[SampleColumns], Counter]:
        ids = np.asarray(ids, np.int64)
        n = len(ids)
        base = ids & ~0x7F
        nid = ids & 0x7F
        ours = np.isin(base, _BASE_IDS) & (nid >= NODE_MIN) & (ids <= 0x7FF)
        for k in np.flatnonzero(np.bincount(nid[ours], minlength=128)).tolist():  # nodes seen
            if k not in self._decoders and (self.nodes is None or k in self.nodes):
                self._decoders[k] = FrameBatchDecoder(k, self.drive_max_age_s)
        found = sorted(self._decoders)
        rejects: Counter = Counter()
        cols: list[SampleColumns] = []
        # the frame checks once for every node, in FrameBatchDecoder's order (error, remote, FD,
        # extended, then the id); each node's decoder then gets only its own plain frames, in
        # order: the same samples and rejects as giving every decoder the whole batch
        fl = None if flags is None else np.asarray(flags, np.uint8)
        rest = ours
        if fl is not None and fl.any():
            left = np.ones(n, bool)
            for bit, reason in _FLAG_REASONS:
                hit = left & ((fl & bit) != 0)
                if (c := int(np.count_nonzero(hit))):
                    rejects[reason] += c
                left &= ~hit
            rest = ours & left
            if (c := int(np.count_nonzero(left & ~ours))):
                rejects["unknown_id"] += c
        elif (c := n - int(np.count_nonzero(ours))):
            rejects["unknown_id"] += c
        if found:
            data = np.asarray(data, np.uint8).reshape(n, 8)
            dlc = np.asarray(dlc, np.int64)
            ts = np.asarray(ts, np.float64)
            if len(found) <= 32:  # a mask per node; a sort pays for more
                masks = [rest & (nid == k) for k in found]
                # None: every frame is this node's (one actuator), passed without a copy
                parts = [None if len(found) == 1 and m.all() else np.flatnonzero(m) for m in masks]
            else:
                rows = np.flatnonzero(rest)
                rows = rows[np.argsort(nid[rows], kind="stable")]  # by node, each in frame order
                sorted_nid = nid[rows]
                lo = np.searchsorted(sorted_nid, found, "left").tolist()
                hi = np.searchsorted(sorted_nid, found, "right").tolist()
                parts = [rows[a:b] for a, b in zip(lo, hi)]
            # a frame's 8 data bytes as one uint64: rows are taken 8x faster than (n, 8) rows
            words = np.ascontiguousarray(data).view(np.uint64).reshape(n)
        for node, r in zip(found, parts if found else ()):
            if r is None:
                blk = self._decoders[node].feed(ids, data, dlc, ts)
            else:
                blk = self._decoders[node].feed(ids[r], words[r].view(np.uint8).reshape(len(r), 8),
                                                dlc[r], ts[r])
            for k, v in blk.rejects.items():
                if k != "other_node":
                    rejects[k] += v
            if len(blk):
                cols.append(columns_from_batch(blk))
        if self.nodes:
            plain = ours if flags is None else ours & (np.asarray(flags) == 0)  # flagged: counted above
            rejects["other_node"] += int(np.count_nonzero(plain & ~np.isin(nid, found)))
        return cols, rejects

    def finish(self) -> tuple[list[SampleColumns], Counter]:
        """The samples the node decoders still hold, and their rejects."""
        rejects: Counter = Counter()
        cols: list[SampleColumns] = []
        for node in sorted(self._decoders):
            blk = self._decoders[node].finish()
            rejects.update(blk.rejects)
            if len(blk):
                cols.append(columns_from_batch(blk))
        return cols, rejects


def can_array_columns(ids, data, dlc, ts, flags, nodes: Iterable[int] | None = None,
                      drive_max_age_s: float = 0.05) -> tuple[list[SampleColumns], Counter]:
    """Vectorised decode of frame arrays of any nodes into columns per node, and the rejects."""
    dec = CanArrayDecoder(nodes, drive_max_age_s)
    cols, rejects = dec.feed(ids, data, dlc, ts, flags)
    tail, more = dec.finish()
    rejects.update(more)
    return concat_by_actuator(cols + tail), rejects


def concat_by_actuator(cols: list[SampleColumns]) -> list[SampleColumns]:
    """One ``SampleColumns`` per actuator (in order of first appearance), parts joined in order."""
    parts: dict[str, list[SampleColumns]] = {}
    for c in cols:
        parts.setdefault(c.actuator, []).append(c)
    return [_join(ps) for ps in parts.values()]


