"""The one pipeline behind serve, replay and demo: columns in, twin, sinks out.

source -> decode (``hydrotwin.adapters.runtime.decode``) -> ``hydrotwin.twin.actuator.Twin`` -> sinks (``hydrotwin.adapters.runtime.sinks``,
Rerun). Replays read recordings through the recording readers (``.log`` through the
vectorised fast path), live runs read buses and topics in receive threads behind a bounded
queue so ingest never waits for estimation.
"""

from __future__ import annotations

import heapq
import json
import math
import queue
import sys
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

from hydrotwin.twin.actuator import Output, Twin

from hydrotwin.adapters.runtime.decode import SampleColumns
from hydrotwin.adapters.runtime.event_log import EventTally


@dataclass
class RunStats:
    frames: int = 0
    samples: int = 0
    rejected: Counter = field(default_factory=Counter)
    damage: list = field(default_factory=list)
    dropped: int = 0  # live: frames the bounded queue could not take
    t_first: float = math.nan
    t_last: float = math.nan
    wall_start: float = field(default_factory=time.monotonic)

    def sim_time_s(self) -> float:
        if not (math.isfinite(self.t_first) and math.isfinite(self.t_last)):
            return 0.0
        return self.t_last - self.t_first


class Pipeline:
    """Feeds sample columns to the twin and its outputs to every sink."""

    def __init__(self, twin: Twin, sinks: list) -> None:
        self.twin = twin
        self.sinks = sinks
        self.stats = RunStats()
        self.tally = EventTally()  # warnings and alarms apart, each raise with its time
        self._closed = False
        self._lock = threading.Lock()

    def push(self, cols: SampleColumns) -> list[Output]:
        if not len(cols):
            return []
        outs = self.twin.feed_arrays(cols.actuator, cols.seq, cols.t_s, cols.values, cols.faulty,
                                     cols.clock)
        self.stats.samples += len(cols)
        self._emit(outs)
        return outs

    def push_many(self, chunks: list[SampleColumns]) -> None:
        """``push`` of each chunk in turn, the twin fed them together (``Twin.feed_many``: the
        chunks that are whole blocks of an actuator have their blocks built in one pass); every
        sink sees the same calls as from ``push``."""
        chunks = [c for c in chunks if len(c)]
        for c, outs in zip(chunks, self.twin.feed_many(chunks)):
            self.stats.samples += len(c)
            self._emit(outs)

    def _emit(self, outs: list[Output]) -> None:
        if not outs:
            return
        st = self.stats
        t0, t1 = outs[0].block.t_s, outs[-1].block.t_s
        st.t_first = t0 if not math.isfinite(st.t_first) else min(st.t_first, t0)
        st.t_last = t1 if not math.isfinite(st.t_last) else max(st.t_last, t1)
        for o in outs:
            if o.events:
                self.tally.add(o.events)
        for s in self.sinks:
            s.handle(outs)

    def tick(self, now_s: float) -> list[Output]:
        """The time passing (live, on the service's clock): the twin's outputs for it (stale
        raised, and the stale state while an input is silent) go to every sink. Not data: they
        do not count in the run's data span."""
        outs = self.twin.tick(now_s)
        if outs:
            for o in outs:
                if o.events:
                    self.tally.add(o.events)  # a stale warning counts like any other raise
            for s in self.sinks:
                s.handle(outs)
        return outs

    def emit_events(self, actuator: str, events) -> None:
        """Events made outside a block (stale from the live watchdog)."""
        if not events:
            return
        self.tally.add(events)
        for s in self.sinks:
            handler = getattr(s, "handle_events", None)
            if handler is not None:
                handler(events)

    def finish(self) -> None:
        """Flush the twin's partial blocks and close every sink (idempotent)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
        try:
            self._emit(self.twin.flush())
        finally:
            for s in self.sinks:
                try:
                    s.close()
                except Exception as exc:  # one broken sink must not lose the others' data
                    print(f"hydrotwin: warning: closing {type(s).__name__}: {exc}", file=sys.stderr)

    def summary(self, decoder_rejects: Counter | None = None, frames: int | None = None) -> dict:
        st = self.stats
        rejected = Counter(decoder_rejects or {})
        acts = self.twin.summary()
        for a in acts.values():
            rejected.update(a.pop("rejected", {}))
        self.tally.into_summary(acts, st.t_first)
        if st.dropped:
            rejected["queue_full"] += st.dropped
        return {
            "frames": st.frames if frames is None else frames,
            "samples": st.samples,
            "rejected": {k: v for k, v in sorted(rejected.items()) if v},
            "damage": [f"{d.where}: {d.reason}" for d in st.damage],
            "sim_time_s": round(st.sim_time_s(), 6),
            # epoch of the first block: events' ``t`` minus this is time since the start
            "t_start": round(st.t_first, 6) if math.isfinite(st.t_first) else None,
            "wall_s": round(time.monotonic() - st.wall_start, 3),
            "actuators": acts,
        }


def write_json(path: str | Path, obj) -> None:
    Path(path).write_text(json.dumps(obj, indent=1, sort_keys=False, allow_nan=False) + "\n",
                          encoding="utf-8")


# ---------------------------------------------------------------- replay sources

def split_columns(cols: SampleColumns, chunk: int) -> Iterator[SampleColumns]:
    for i in range(0, len(cols), chunk):
        sl = slice(i, i + chunk)
        yield SampleColumns(cols.actuator, cols.seq[sl], cols.t_s[sl], cols.values[sl],
                            cols.faulty[sl], cols.clock)


def interleave(columns: list[SampleColumns], chunk: int = 1000) -> Iterator[SampleColumns]:
    """Chunks of several actuators' columns merged in time order (deterministic)."""
    iters = [split_columns(c, chunk) for c in columns]
    heap: list = []
    for i, it in enumerate(iters):
        c = next(it, None)
        if c is not None:
            heapq.heappush(heap, (float(c.t_s[0]), i, c))
    while heap:
        _, i, c = heapq.heappop(heap)
        yield c
        nxt = next(iters[i], None)
        if nxt is not None:
            heapq.heappush(heap, (float(nxt.t_s[0]), i, nxt))


class Pacer:
    """Sleeps so records come out at ``speed`` times their original rate (None: no pacing);
    with a ``stop`` event the wait ends early when it is set, and ``wait`` returns False.
    The one pacing loop: play, replay and the virtual bench use it. ``late_s``: how late the
    last wait woke up (0 for the first record, which sets the time origin)."""

    def __init__(self, speed: float | None, stop: threading.Event | None = None, *,
                 clock=time.monotonic, sleep=None) -> None:
        self.speed = speed
        self.stop = stop
        self.clock = clock
        self.sleep = sleep
        self.late_s = 0.0
        self._t0: float | None = None
        self._w0 = 0.0

    def wait(self, t_record: float) -> bool:
        if not self.speed:
            return True
        if self._t0 is None:
            self._t0, self._w0 = t_record, self.clock()
            return True
        due = self._w0 + (t_record - self._t0) / self.speed
        delay = due - self.clock()
        if delay > 0:
            if self.sleep is None and self.stop is not None:
                if self.stop.wait(delay):
                    return False
            else:
                (self.sleep or time.sleep)(delay)
        self.late_s = max(0.0, self.clock() - due)
        return True


def add_speed_arguments(p, speed_help: str, fast_help: str = "as fast as possible") -> None:
    """``--speed X`` / ``--fast`` (one or the other) of the commands that pace (``speed_of``)."""
    g = p.add_mutually_exclusive_group()
    g.add_argument("--speed", type=float, default=1.0, metavar="X", help=speed_help)
    g.add_argument("--fast", action="store_true", help=fast_help)


def speed_of(args) -> float | None:
    """The ``Pacer`` speed the options ask for (None: --fast); UserError for a speed <= 0."""
    if args.fast:
        return None
    if not args.speed > 0:
        from hydrotwin.adapters.errors import UserError

        raise UserError(f"--speed must be > 0, got {args.speed}")
    return args.speed


class Progress:
    """A one-line progress bar on stderr (only when it is a terminal, or forced)."""

    def __init__(self, total: float | None, label: str, enabled: bool | None = None) -> None:
        self.total = total
        self.label = label
        self.enabled = sys.stderr.isatty() if enabled is None else enabled
        self._last = 0.0

    def update(self, done: float) -> None:
        if not self.enabled:
            return
        now = time.monotonic()
        if now - self._last < 0.2:
            return
        self._last = now
        if not self.total:
            print(f"\r{self.label} {done:9.1f} s of data", end="", file=sys.stderr, flush=True)
            return
        frac = min(done / self.total, 1.0)
        bar = "#" * int(frac * 30)
        print(f"\r{self.label} [{bar:<30}] {100 * frac:5.1f} %", end="", file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.enabled:
            print(file=sys.stderr)


# ---------------------------------------------------------------- live ingest

class RecordQueue:
    """The bounded FIFO of ``(kind, record)`` between the receive threads and the filter.

    A ``queue.SimpleQueue`` (its put and get are C calls; ``queue.Queue`` runs a Python condition
    for each, about 2.6 us a record more, which a worker fed 5,000 messages a second pays on
    both threads) with its bound kept by the producers: ``offer`` refuses a record while
    ``maxsize`` wait. Each producer checks before it puts, so with k receive threads the queue
    may hold up to k - 1 records past the bound.
    """

    def __init__(self, maxsize: int) -> None:
        self.maxsize = maxsize
        self._q: queue.SimpleQueue = queue.SimpleQueue()

    def offer(self, item) -> bool:
        """Put ``item`` unless ``maxsize`` items wait; whether it was put."""
        if self._q.qsize() >= self.maxsize:
            return False
        self._q.put(item)
        return True

    def get(self, timeout_s: float):
        """The oldest item, or None after ``timeout_s``."""
        try:
            return self._q.get(timeout=timeout_s)
        except queue.Empty:
            return None

    def drain(self, max_items: int = 4096) -> list:
        """Up to ``max_items`` items that wait now, oldest first."""
        items = []
        get = self._q.get_nowait
        try:
            while len(items) < max_items:
                items.append(get())
        except queue.Empty:
            pass
        return items

    def qsize(self) -> int:
        return self._q.qsize()

    def empty(self) -> bool:
        return self._q.empty()


class ReceiveThread(threading.Thread):
    """Pulls records from one live source into a bounded queue; never blocks on the twin.

    ``recv(timeout)`` returns a record or None; records the queue cannot take are dropped and
    counted. ``on_record`` (the raw recorder) sees every record, dropped or not. Once stopped,
    it still takes what the source already holds (``recv(0)`` until None, for at most
    ``DRAIN_S``, under the service's 2 s wait for its threads): a stop loses nothing that had
    reached the process.
    """

    DRAIN_S = 1.0

    def __init__(self, name: str, recv, q: RecordQueue, kind: str, on_record=None,
                 on_error=None) -> None:
        super().__init__(name=f"recv-{name}", daemon=True)
        self.recv = recv
        self.q = q
        self.kind = kind
        self.on_record = on_record
        self.on_error = on_error
        self.stop_flag = threading.Event()
        self.received = 0
        self.dropped = 0

    def run(self) -> None:
        while not self.stop_flag.is_set():
            try:
                rec = self.recv(0.05)
            except Exception as exc:
                if self.on_error is None or not self.on_error(self, exc):
                    return
                continue
            if rec is not None:
                self._take(rec)
        deadline = time.monotonic() + self.DRAIN_S
        while time.monotonic() < deadline:
            try:
                rec = self.recv(0)
            except Exception:  # the source is closing: what it still held is gone with it
                return
            if rec is None:
                return
            self._take(rec)

    def _take(self, rec) -> None:
        self.received += 1
        if self.on_record is not None:
            self.on_record(rec)
        if not self.q.offer((self.kind, rec)):
            self.dropped += 1
