"""``hydrotwin serve``: the live twin on buses and topics until SIGINT or SIGTERM."""

from __future__ import annotations

import sys
import threading
import time
from itertools import groupby
from operator import itemgetter

from hydrotwin.adapters.address import parse_address
from hydrotwin.adapters.runtime import heap
from hydrotwin.adapters.runtime import stop_signals as signals
from hydrotwin.adapters.errors import UserError
from hydrotwin.adapters.runtime.decode import Batcher, CanDecoder, ColumnBatcher, ZenohDecoder
from hydrotwin.adapters.runtime.live_sources import CanLiveSource, ZenohLiveSource
from hydrotwin.adapters.runtime.pipeline import Pipeline, ReceiveThread, RecordQueue, write_json
from hydrotwin.adapters.runtime.sinks import CanTwinStateSink, ZenohStateSink
from hydrotwin.adapters.cli.twin_options import add_twin_arguments, build_file_sinks, build_twin, write_baseline
from hydrotwin.adapters.zenoh.session import add_zenoh_arguments, open_session, options_from_args, release
from hydrotwin.adapters.cli.commands.replay_cmd import print_result

HELP = "Run the twin live on CAN buses or Zenoh topics (until SIGINT/SIGTERM)."
STOPS_ON_SIGNAL = True  # see hydrotwin.adapters.runtime.stop_signals
SETTLES_HEAP = True  # the service's start-up is frozen once built (hydrotwin.adapters.runtime.heap)


def add_arguments(p) -> None:
    p.add_argument("--from", dest="sources", action="append", required=True, metavar="ADDRESS",
                   help="can:<interface>:<channel> or zenoh:<key expression> (repeatable)")
    p.add_argument("--to", dest="targets", action="append", default=[], metavar="ADDRESS",
                   help="where TWIN_STATE frames (can:...) or state/alarm messages (zenoh:...) go "
                        "(repeatable)")
    add_twin_arguments(p)
    p.add_argument("--viewer", metavar="URL",
                   help="stream the dashboard to a running Rerun server (rerun+http://127.0.0.1:9876/proxy)")
    p.add_argument("--record", metavar="FILE", help="record the raw telemetry (.log/.asc/.blf/.mf4/.jsonl)")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    p.add_argument("--queue", type=int, default=200_000, metavar="N",
                   help="bounded queue between receive threads and the filter (default 200000)")
    p.add_argument("--quiet", action="store_true",
                   help="no start-up lines, no first-seen lines, no result table (errors still print)")
    add_zenoh_arguments(p)


CHUNK_MAX = 1000  # samples per actuator handed to the twin in one call


class Service:
    """Receive threads -> bounded queue -> decode -> twin -> sinks; the twin ticked on the wall
    clock (it judges silence: stale is one of its outputs)."""

    def __init__(self, args, wall_watchdog: bool = True) -> None:
        self.sources: list = []
        self.recorder = None
        self.session = None
        try:
            self._setup(args, wall_watchdog)
        except BaseException:
            self._abandon()
            raise

    def _abandon(self) -> None:
        """Close what a failed start-up opened (buses, recorder, session): the error stays one
        line, without python-can's "not properly shut down" or an empty recording behind."""
        for s in self.sources:
            try:
                s.close()
            except Exception:  # noqa: BLE001 - closing after a failure must not hide it
                pass
        if self.recorder is not None:
            try:
                self.recorder.close()
                if getattr(self.recorder, "records", None) == 0:
                    for p in getattr(self.recorder, "paths", []):
                        p.unlink(missing_ok=True)
            except Exception:  # noqa: BLE001
                pass
        release(session=self.session)
        self.session = None

    def _setup(self, args, wall_watchdog: bool) -> None:
        self.args = args
        # live: silence is judged on the wall clock; a simulation at full speed (demo) judges it
        # on the data's own timestamps only (gaps inside the stream), as a replay does
        self.wall_watchdog = wall_watchdog
        self.stop = threading.Event()
        self.twin = build_twin(args)
        self.session = None
        self.sources: list = []
        self.threads: list[ReceiveThread] = []
        self.q = RecordQueue(args.queue)
        from hydrotwin.adapters.can.machine_decoder import decoder_from_config
        # [can] in the config: the machine's own layout (rates from the data, into the twin)
        self.decoders = {"can": decoder_from_config(getattr(args, "config", None), self.twin, args.node),
                         "zenoh": ZenohDecoder()}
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
            self.recorder = _open_recorder(args.record, addrs, bool(getattr(args, "overwrite", False)))
        by_address = {}
        for a in addrs:
            src = CanLiveSource(str(a)) if a.kind == "can" else ZenohLiveSource(self.session, a.key_expr)
            by_address[str(a)] = src
            self.sources.append(src)
            self.threads.append(ReceiveThread(str(a), src.recv, self.q, a.kind,
                                              on_record=self.recorder.write if self.recorder else None))
        sinks = build_file_sinks(args, self.twin, source="serve:" + ",".join(args.sources))
        if not getattr(args, "quiet", False):  # each raised warning/alarm live, with its times
            from hydrotwin.adapters.runtime.event_log import ConsoleEvents
            sinks.append(ConsoleEvents("hydrotwin serve"))
        for t in targets:
            if t.kind == "can":
                # back onto the bus the telemetry comes from: share it (one bus, one reconnect)
                shared = by_address.get(str(t))
                machine = getattr(self.decoders["can"], "machine", None)  # [can]: its layout
                if machine is not None:
                    from hydrotwin.adapters.can.machine_encoder import MachineTwinStateSink as _S
                    sink = (lambda bus, owns_bus=True: _S(machine, bus, owns_bus=owns_bus))
                else:
                    sink = CanTwinStateSink
                if shared is not None:
                    sinks.append(sink(shared, owns_bus=False))
                else:
                    from hydrotwin.adapters.can.bus import open_bus
                    sinks.append(sink(open_bus(str(t))))
            else:
                sinks.append(ZenohStateSink(self.session))
        self.pipe = Pipeline(self.twin, sinks)

    def _say(self, line: str) -> None:
        """A start-up or progress line on stderr (not with --quiet)."""
        if not getattr(self.args, "quiet", False):
            print(f"hydrotwin serve: {line}", file=sys.stderr, flush=True)

    def _first_seen(self, actuator: str, kind: str) -> None:
        line = f"first telemetry from {actuator} ({kind})"
        if self.session is not None and any(t.startswith("zenoh:") for t in self.args.targets):
            from hydrotwin.adapters.zenoh.telemetry import STATE_KEY_TEMPLATE, split_actuator

            machine, name = split_actuator(actuator)
            line += f"; its state on {STATE_KEY_TEMPLATE.format(machine=machine, actuator=name)}"
        self._say(line)

    def announce(self) -> None:
        """What serve listens on and where it publishes, then that it waits for telemetry."""
        args = self.args
        for a in args.sources:
            addr = parse_address(a)
            if addr.kind == "can":
                self._say(f"listening on {a} (python-can {addr.interface}, channel {addr.channel})")
            else:
                self._say(f"subscribed to {addr.key_expr} on Zenoh")
        if self.session is not None:
            o = options_from_args(args)
            listen = ", ".join(o.listen) or ("none" if o.mode == "client" else
                                             "tcp/127.0.0.1:0 (a free loopback port)")
            self._say(f"Zenoh session: {o.mode}, listen {listen}, connect "
                      f"{', '.join(o.connect) or 'none'}" + (f", config {o.config_file}" if o.config_file else ""))
        for t in args.targets:
            addr = parse_address(t)
            if addr.kind == "can":
                self._say(f"publishing TWIN_STATE frames on {t}")
            else:
                self._say("publishing hydraulics/<machine>/<actuator>/twin/state (10 Hz) and "
                          "/twin/alarm (each event); answering queries on hydraulics/*/*/twin/state")
        self._say("waiting for telemetry (SIGINT or SIGTERM stops, writing everything)")

    def written(self) -> list[str]:
        """The files this run wrote, for the closing line."""
        args = self.args
        out = []
        for what, opt in (("events", "events"), ("dashboard", "rrd"), ("telemetry", "record"),
                          ("summary", "summary"), ("baseline", "save_baseline")):
            path = getattr(args, opt, None)
            if path:
                out.append(f"{what} {path}")
        return out

    def run(self) -> dict:
        for th in self.threads:
            th.start()
        t_end = None if self.args.duration is None else time.monotonic() + self.args.duration
        next_watch = 0.0
        try:
            while not self.stop.is_set():
                if t_end is not None and time.monotonic() >= t_end:
                    break
                first = self.q.get(0.05)
                items = ([first] if first is not None else []) + self.q.drain()
                self._process(items)
                now = time.monotonic()
                if self.wall_watchdog and now >= next_watch:
                    # the twin's clock: stale, and the stale state at 10 Hz, are its outputs
                    self.pipe.tick(now)
                    next_watch = now + 0.1
        finally:
            self.shutdown()
        return self.summary()

    def _process(self, items) -> None:
        now = time.monotonic()
        ready: list = []
        for kind, run in groupby(items, key=itemgetter(0)):  # each run of one kind's records, in order
            recs = [rec for _, rec in run]
            self.pipe.stats.frames += len(recs)
            if kind == "zenoh":  # messages (often batches of samples) decoded as arrays, together
                gots = self.decoders[kind].feed_columns_many(recs)
            else:
                gots = [self.decoders[kind].feed(rec) for rec in recs]
            for got in gots:
                for s in got:
                    if s.actuator not in self.last_rx:
                        self._first_seen(s.actuator, kind)
                    self.last_rx[s.actuator] = now
                ready += self.batchers[kind].add(got)
        # hand on partial batches at once: latency matters more than per-call overhead here
        for b in self.batchers.values():
            ready += b.drain()
        self.pipe.push_many(ready)

    def shutdown(self) -> None:
        for th in self.threads:
            th.stop_flag.set()
        for th in self.threads:
            th.join(timeout=2.0)
        self._process(self.q.drain(max_items=10**9))
        for kind, d in self.decoders.items():
            for cols in self.batchers[kind].add(d.flush()) + self.batchers[kind].drain():
                self.pipe.push(cols)
        self.pipe.stats.dropped = sum(th.dropped for th in self.threads)
        self.pipe.finish()
        for s in self.sources:
            s.close()
        if self.recorder is not None:
            self.recorder.close()
            if getattr(self.recorder, "records", None) == 0:  # never an empty recording behind
                for p in getattr(self.recorder, "paths", []):
                    p.unlink(missing_ok=True)
                self.args.record = None  # not among what was written
        release(session=self.session)
        self.session = None

    def summary(self) -> dict:
        rej = self.decoders["can"].rejects + self.decoders["zenoh"].rejects
        s = self.pipe.summary(rej)
        s["received"] = sum(th.received for th in self.threads)
        s["outages"] = sum(getattr(src, "outages", 0) for src in self.sources)
        return s


def _open_recorder(path: str, addrs, overwrite: bool = False):
    kinds = {a.kind for a in addrs}
    out = parse_address(path)
    if out.kind != "file":
        raise UserError(f"--record {path}: expected a file path")
    if len(kinds) != 1 or out.carries not in kinds:
        raise UserError(f"--record {path}: a .{out.fmt} file records {out.carries} traffic; "
                        f"the sources carry {', '.join(sorted(kinds))}")
    from hydrotwin.adapters.recording_files import open_writer
    return open_writer(path, overwrite=overwrite)  # checked against --overwrite at start-up


def run(args) -> int:
    svc = Service(args)
    heap.settle()  # everything the service runs on is built: the run's collections skip it
    put_back = signals.install_stop(svc.stop)
    try:
        svc.announce()
        summary = svc.run()
    finally:
        put_back()
    if args.summary:
        write_json(args.summary, summary)
    if args.save_baseline:
        write_baseline(args.save_baseline, svc.twin)
    if not args.quiet:
        print_result(summary)
        written = svc.written()
        print("wrote: " + ("; ".join(written) if written else "no files (--events, --rrd, --record, "
                                                             "--summary write them)"))
        if args.rrd:
            print(f"open the dashboard:  rerun {args.rrd}")
    return 0
