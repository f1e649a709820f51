"""``hydrotwin serve``: the live twin on buses and topics until SIGINT or SIGTERM."""

from __future__ import annotations

import queue
import threading
import time

from hydrotwin.adapters.address import parse_address
from hydrotwin.adapters.runtime import stop_signals as signals
from hydrotwin.adapters.errors import UserError
from hydrotwin.adapters.runtime.decode import Batcher, CanDecoder, ColumnBatcher, ZenohDecoder
from hydrotwin.adapters.runtime.live_sources import CanLiveSource, ZenohLiveSource
from hydrotwin.adapters.runtime.pipeline import Pipeline, ReceiveThread, drain, write_json
from hydrotwin.adapters.runtime.sinks import CanTwinStateSink, ZenohStateSink
from hydrotwin.adapters.cli.twin_options import add_twin_arguments, build_file_sinks, build_twin, write_baseline
from hydrotwin.adapters.zenoh.session import add_zenoh_arguments, open_session, options_from_args, release
from hydrotwin.adapters.cli.commands.replay_cmd import print_result

HELP = "Run the twin live on CAN buses or Zenoh topics (until SIGINT/SIGTERM)."
STOPS_ON_SIGNAL = True  # see hydrotwin.adapters.runtime.stop_signals


def add_arguments(p) -> None:
    p.add_argument("--from", dest="sources", action="append", required=True, metavar="ADDRESS",
                   help="can:<interface>:<channel> or zenoh:<key expression> (repeatable)")
    p.add_argument("--to", dest="targets", action="append", default=[], metavar="ADDRESS",
                   help="where TWIN_STATE frames (can:...) or state/alarm messages (zenoh:...) go")
    add_twin_arguments(p)
    p.add_argument("--viewer", metavar="URL",
                   help="stream the dashboard to a running Rerun server (rerun+http://127.0.0.1:9876/proxy)")
    p.add_argument("--record", metavar="FILE", help="record the raw telemetry (.log/.asc/.blf/.mf4/.jsonl)")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    p.add_argument("--queue", type=int, default=200_000, metavar="N",
                   help="bounded queue between receive threads and the filter (default 200000)")
    p.add_argument("--quiet", action="store_true")
    add_zenoh_arguments(p)


CHUNK_MAX = 1000  # samples per actuator handed to the twin in one call


class Service:
    """Receive threads -> bounded queue -> decode -> twin -> sinks; stale watchdog on wall time."""

    def __init__(self, args, wall_watchdog: bool = True) -> None:
        self.args = args
        # live: silence is judged on the wall clock; a simulation at full speed (demo) judges it
        # on the data's own timestamps only (gaps inside the stream), as a replay does
        self.wall_watchdog = wall_watchdog
        self.stop = threading.Event()
        self.twin = build_twin(args)
        self.session = None
        self.sources: list = []
        self.threads: list[ReceiveThread] = []
        self.q: queue.Queue = queue.Queue(maxsize=args.queue)
        self.decoders = {"can": CanDecoder(args.node), "zenoh": ZenohDecoder()}
        # everything one pass of the loop took off the queue goes to the twin as one chunk per
        # actuator (up to a second of samples): no wait when the twin keeps up (a pass then
        # holds a frame or a message), and chunks grow with a backlog, where the twin's per-call
        # cost (a few hundred us) would otherwise keep it behind
        self.batchers = {"can": Batcher(CHUNK_MAX, "seq"), "zenoh": ColumnBatcher(CHUNK_MAX)}
        self.recorder = None
        self.last_rx: dict[str, float] = {}
        addrs = [parse_address(a) for a in args.sources]
        targets = [parse_address(a) for a in args.targets]
        for a in addrs + targets:
            if a.kind == "file":
                raise UserError(f"{a}: serve reads buses and topics; replay a recording with 'hydrotwin replay'")
        if any(a.kind == "zenoh" for a in addrs + targets):
            self.session = open_session(options_from_args(args)).__enter__()
        if args.record:
            self.recorder = _open_recorder(args.record, addrs)
        by_address = {}
        for a in addrs:
            src = CanLiveSource(str(a)) if a.kind == "can" else ZenohLiveSource(self.session, a.key_expr)
            by_address[str(a)] = src
            self.sources.append(src)
            self.threads.append(ReceiveThread(str(a), src.recv, self.q, a.kind,
                                              on_record=self.recorder.write if self.recorder else None))
        sinks = build_file_sinks(args, self.twin, source="serve:" + ",".join(args.sources))
        for t in targets:
            if t.kind == "can":
                # back onto the bus the telemetry comes from: share it (one bus, one reconnect)
                shared = by_address.get(str(t))
                if shared is not None:
                    sinks.append(CanTwinStateSink(shared, owns_bus=False))
                else:
                    from hydrotwin.adapters.can.bus import open_bus
                    sinks.append(CanTwinStateSink(open_bus(str(t))))
            else:
                sinks.append(ZenohStateSink(self.session))
        self.pipe = Pipeline(self.twin, sinks)

    def run(self) -> dict:
        for th in self.threads:
            th.start()
        t_end = None if self.args.duration is None else time.monotonic() + self.args.duration
        next_watch = 0.0
        try:
            while not self.stop.is_set():
                if t_end is not None and time.monotonic() >= t_end:
                    break
                try:
                    first = self.q.get(timeout=0.05)
                except queue.Empty:
                    first = None
                items = ([first] if first is not None else []) + drain(self.q)
                self._process(items)
                now = time.monotonic()
                if self.wall_watchdog and now >= next_watch:
                    self._watchdog(now)
                    next_watch = now + 0.1
        finally:
            self.shutdown()
        return self.summary()

    def _process(self, items) -> None:
        now = time.monotonic()
        for kind, rec in items:
            self.pipe.stats.frames += 1
            if kind == "zenoh":  # a message (often a batch of samples) decoded as arrays
                got = self.decoders[kind].feed_columns(rec)
            else:
                got = self.decoders[kind].feed(rec)
            for s in got:
                self.last_rx[s.actuator] = now
            for cols in self.batchers[kind].add(got):
                self.pipe.push(cols)
        # hand on partial batches at once: latency matters more than per-call overhead here
        for b in self.batchers.values():
            for cols in b.drain():
                self.pipe.push(cols)

    def _watchdog(self, now: float) -> None:
        stale_s = self.twin.config.stale_s
        for name, t_rx in self.last_rx.items():
            a = self.twin.actuators.get(name)
            if a is None or a.monitor.stale_active or now - t_rx <= stale_s:
                continue
            t_evt = (a.last_t if a.last_t == a.last_t else 0.0) + (now - t_rx)
            self.pipe.emit_events(name, a.stale(t_evt, True))

    def shutdown(self) -> None:
        for th in self.threads:
            th.stop_flag.set()
        for th in self.threads:
            th.join(timeout=2.0)
        self._process(drain(self.q, max_items=10**9))
        for kind, d in self.decoders.items():
            for cols in self.batchers[kind].add(d.flush()) + self.batchers[kind].drain():
                self.pipe.push(cols)
        self.pipe.stats.dropped = sum(th.dropped for th in self.threads)
        self.pipe.finish()
        for s in self.sources:
            s.close()
        if self.recorder is not None:
            self.recorder.close()
        release(session=self.session)
        self.session = None

    def summary(self) -> dict:
        rej = self.decoders["can"].rejects + self.decoders["zenoh"].rejects
        s = self.pipe.summary(rej)
        s["received"] = sum(th.received for th in self.threads)
        s["outages"] = sum(getattr(src, "outages", 0) for src in self.sources)
        return s


def _open_recorder(path: str, addrs):
    kinds = {a.kind for a in addrs}
    out = parse_address(path)
    if out.kind != "file":
        raise UserError(f"--record {path}: expected a file path")
    if len(kinds) != 1 or out.carries not in kinds:
        raise UserError(f"--record {path}: a .{out.fmt} file records {out.carries} traffic; "
                        f"the sources carry {', '.join(sorted(kinds))}")
    from hydrotwin.adapters.recording_files import open_writer
    return open_writer(path)


def run(args) -> int:
    svc = Service(args)
    put_back = signals.install_stop(svc.stop)
    try:
        summary = svc.run()
    finally:
        put_back()
    if args.summary:
        write_json(args.summary, summary)
    if args.save_baseline:
        write_baseline(args.save_baseline, svc.twin)
    if not args.quiet:
        print_result(summary)
    return 0
