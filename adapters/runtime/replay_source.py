"""Sample columns from any recording, chosen by file suffix (one reader interface).

``.log``/``.log.gz``: read into frame arrays block by block (a few MB of text each) and
decoded per node with numpy (fast path; memory does not grow with the recording's length);
``.asc``/``.blf``/``.mf4``: python-can's readers through ``CanRecordingReader``;
``.jsonl``/``.jsonl.gz``: Zenoh telemetry records. Damage is collected, never raised:
the caller reports it and exits 3 after processing the rest.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Iterator

from hydrotwin.adapters.address import parse_address
from hydrotwin.adapters.errors import UserError
from hydrotwin.adapters.recording_base import check_recording
from hydrotwin.adapters.runtime.decode import Batcher, CanArrayDecoder, CanDecoder, SampleColumns, ZenohDecoder
from hydrotwin.adapters.runtime.pipeline import interleave


class ReplaySource:
    """``config``: a config file whose ``[can]`` section names the machine's own layout (then
    CAN frames go through ``MachineDecoder``; ``twin`` gets each actuator's rates from it)."""

    def __init__(self, path: str | Path, nodes: list[int] | None = None, chunk: int = 1000,
                 config: str | Path | None = None, twin=None) -> None:
        from hydrotwin.adapters.can.machine import load_machine

        self.machine = load_machine(config)
        self.twin = twin
        self.path = Path(path)
        if not self.path.exists():
            raise UserError(f"{self.path}: recording not found")
        addr = parse_address(str(path))
        if addr.kind != "file":
            raise UserError(f"{path}: not a recording file")
        self.fmt = addr.fmt
        check_recording(self.path, self.fmt)  # empty or not this format at all: exit 2, not "damaged"
        self.nodes = nodes
        self.chunk = chunk
        self.frames = 0
        self.rejects: Counter = Counter()
        self.damage: list = []
        self.kind = addr.carries
        self.span_s: float | None = None  # known before the first chunk for plain .log files

    def __iter__(self) -> Iterator[tuple[float, SampleColumns]]:
        """(record time of the chunk's first sample, columns), in time order."""
        if self.machine is not None and self.kind == "can":
            yield from self._machine()
        elif self.fmt in ("log", "log.gz"):
            yield from self._log_fast()
        elif self.kind == "can":
            yield from self._records(self._can_records(), CanDecoder(self.nodes), "seq",
                                     lambda m: m.timestamp)
        else:
            yield from self._records(self._zenoh_records(), ZenohDecoder(), "sender",
                                     lambda r: r.rt)

    def _log_fast(self):
        from hydrotwin.adapters.can.recordings import iter_log_arrays, log_span_s

        self.span_s = log_span_s(self.path)
        dec = CanArrayDecoder(self.nodes)
        yield from self._decoded(iter_log_arrays(self.path, self.damage), dec.feed, dec.finish)

    def _decoded(self, frame_arrays, feed, finish):
        """(t, columns) of frame arrays decoded by ``feed`` (and what ``finish`` still holds)."""
        for arrays in frame_arrays:
            self.frames += len(arrays[0])
            cols, rejects = feed(*arrays)
            self.rejects.update(rejects)
            for c in interleave(cols, self.chunk):
                yield float(c.t_s[0]), c
        cols, rejects = finish()
        self.rejects.update(rejects)
        for c in interleave(cols, self.chunk):
            yield float(c.t_s[0]), c

    def _machine(self):
        """A machine's own layout: frame arrays (``.log`` read as arrays, other formats in
        batches of messages) through ``MachineDecoder``."""
        from hydrotwin.adapters.can.machine_decoder import MachineDecoder, attach, frame_arrays
        from hydrotwin.adapters.can.recordings import iter_log_arrays, log_span_s

        dec = MachineDecoder(self.machine, attach(self.twin, self.machine) if self.twin is not None else None,
                             nodes=self.nodes)
        self.decoder = dec
        if self.fmt in ("log", "log.gz"):
            self.span_s = log_span_s(self.path)
            blocks = iter_log_arrays(self.path, self.damage)
        else:
            blocks = (frame_arrays(b) for b in _batches(self._can_records(), 20000))
        yield from self._decoded(blocks, dec.feed_arrays, dec.finish)

    def _can_records(self):
        from hydrotwin.adapters.can.recordings import open_reader

        reader = open_reader(self.path)
        try:
            yield from reader
        finally:
            self.damage += reader.damage
            # Vector event lines: counted by kind, never damage; notes (no End TriggerBlock) said once
            for kind, n in getattr(reader, "events", {}).items():
                self.rejects[f"vector event: {kind}"] += n
            for note in getattr(reader, "notes", []) if not reader.damage else []:  # damage says more
                import sys
                print(f"hydrotwin: note: {note}", file=sys.stderr)

    def _zenoh_records(self):
        from hydrotwin.adapters.zenoh.jsonl_recording import JsonlRecordingReader, segment_paths

        for p in segment_paths(self.path):
            reader = JsonlRecordingReader(p)
            try:
                yield from reader
            finally:
                self.damage += reader.damage

    def _records(self, records, decoder, clock: str, t_of):
        batcher = Batcher(self.chunk, clock)
        for rec in records:
            self.frames += 1
            for c in batcher.add(decoder.feed(rec)):
                yield t_of(rec), c
        for c in batcher.add(decoder.flush()) + batcher.drain():
            yield float(c.t_s[-1]), c
        self.rejects.update(decoder.rejects)


def _batches(records, n: int):
    batch: list = []
    for r in records:
        batch.append(r)
        if len(batch) >= n:
            yield batch
            batch = []
    if batch:
        yield batch
