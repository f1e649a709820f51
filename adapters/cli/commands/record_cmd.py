"""``hydrotwin record``: traffic of a bus into a recording, until SIGINT/SIGTERM or --duration.

Sources and writers are looked up by what the address carries (``Address.kind`` / ``carries``):
``SOURCES[kind](address, args)`` gives an object with ``recv(timeout) -> record | None`` and
``close()`` (CAN: ``CanLiveSource``, which rides out a bus that goes away); the writer comes
from the suffix table of ``hydrotwin.adapters.recording_files``.

- CAN: python-can frames (receive timestamps by the interface) into .log .log.gz .asc .blf .mf4,
  as they are (29-bit ids, CAN FD, error frames). ``--config`` with a ``[can]`` section (checked
  before the bus opens) counts the machine's mapped messages as they arrive (``MachineTally``) and
  says at the end what came of each, at what rate, and what never came; ``--only-machine``
  writes just the machine's frames (mapped messages, J1939 transport frames of a mapped PGN).
- Zenoh: every sample on the key expression as a raw ``ZenohRecord`` (``rt`` = receive time,
  Unix s; key; payload bytes as received) into .jsonl / .jsonl.gz (``hydrotwin.adapters.zenoh.jsonl_recording``);
  the session comes from the ``--zenoh-*`` options (default: loopback only, no scouting).
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

from hydrotwin.adapters.address import Address, parse_address
from hydrotwin.adapters.recording_files import open_writer
from hydrotwin.adapters.runtime.live_sources import CanLiveSource
from hydrotwin.adapters.runtime import stop_signals as signals
from hydrotwin.adapters.errors import UserError
from hydrotwin.adapters.cli.outputs import add_overwrite_argument, check_outputs
from hydrotwin.adapters.cli.twin_options import add_machine_arguments, machine_of
from hydrotwin.adapters.zenoh.session import add_zenoh_arguments, options_from_args

HELP = ("Record a bus into a file: CAN to .log .log.gz .asc .blf .mf4, Zenoh to .jsonl .jsonl.gz; "
        "rotation; stops cleanly.")
STOPS_ON_SIGNAL = True  # see hydrotwin.adapters.runtime.stop_signals


def _can_source(addr: Address, args=None) -> CanLiveSource:
    return CanLiveSource(str(addr))


class ZenohSource:
    """Raw Zenoh samples on a key expression, stamped with their receive time."""

    def __init__(self, addr: Address, args=None) -> None:
        from hydrotwin.adapters.zenoh.telemetry import ZenohTelemetrySource

        opts = options_from_args(args) if args is not None else None
        self.key_expr = addr.key_expr
        self.inner = ZenohTelemetrySource(opts, addr.key_expr)
        self.header = {"source": "hydrotwin record", "key_expr": addr.key_expr}

    def recv(self, timeout: float):
        return self.inner.recv(timeout)

    def close(self) -> None:
        self.inner.close()


SOURCES: dict[str, Callable[..., object]] = {"can": _can_source, "zenoh": ZenohSource}


def add_arguments(p) -> None:
    p.add_argument("--from", dest="source", required=True, metavar="ADDRESS",
                   help="bus to record, e.g. can:socketcan:vcan0, can:virtual:bench, "
                        "zenoh:hydraulics/**")
    p.add_argument("--out", required=True, metavar="FILE", help="recording; the suffix chooses the format "
                   "(CAN: .log .log.gz .asc .blf .mf4; Zenoh: .jsonl .jsonl.gz)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--rotate-size", type=float, metavar="MB", help="new segment FILE.001... every MB (10^6 bytes)")
    g.add_argument("--rotate-time", type=float, metavar="S", help="new segment every S seconds")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    add_machine_arguments(p, "recorded")
    add_overwrite_argument(p)
    add_zenoh_arguments(p)


def record(source, writer, *, stop: threading.Event, duration_s: float | None = None,
           keep: Callable[[object], bool] | None = None) -> int:
    """Copy records from ``source`` to ``writer`` until ``stop`` is set or ``duration_s`` passed;
    ``keep(record)`` (if given) sees every record and says whether it is written."""
    end = None if duration_s is None else time.monotonic() + duration_s
    n = 0
    while not stop.is_set():
        timeout = 0.1 if end is None else min(0.1, end - time.monotonic())
        if timeout <= 0:
            break
        rec = source.recv(timeout)
        if rec is not None and (keep is None or keep(rec)):
            writer.write(rec)
            n += 1
    return n


def machine_keep(machine, only_machine: bool):
    """(tally, keep) for ``record``: every frame counted, all kept or the machine's only."""
    from hydrotwin.adapters.can.machine_tally import MachineTally

    tally = MachineTally(machine)
    if only_machine:
        return tally, tally.add

    def keep(rec) -> bool:
        tally.add(rec)
        return True
    return tally, keep


def run(args) -> int:
    src = parse_address(args.source)
    out = parse_address(args.out)
    if src.kind == "file":
        raise UserError(f"--from {args.source}: a file is not a live source (use 'play' to put it on a bus)")
    if out.kind != "file":
        raise UserError(f"--out {args.out}: expected a recording file path")
    if src.kind not in SOURCES:
        raise UserError(f"--from {args.source}: recording {src.kind} traffic is not supported here")
    if out.carries != src.kind:
        raise UserError(f"--out {args.out}: a .{out.fmt} file holds {out.carries} traffic, "
                        f"but --from is {src.kind}")
    for name in ("rotate_size", "rotate_time", "duration"):
        v = getattr(args, name)
        if v is not None and not v > 0:
            raise UserError(f"--{name.replace('_', '-')} must be > 0")
    machine = machine_of(args, src.kind)  # a bad map: one line, before anything opens
    check_outputs([out.path], args.overwrite)  # before the source is opened or a file created
    tally, keep = machine_keep(machine, args.only_machine) if machine is not None else (None, None)
    if out.fmt == "mf4" and args.rotate_time is None:
        print("hydrotwin record: note: .mf4 is written when a segment closes; a kill -9 loses the "
              "open segment (--rotate-time 1 bounds the loss to 1 s)", file=sys.stderr)
    stop = threading.Event()
    put_back = signals.install_stop(stop)
    try:
        source = SOURCES[src.kind](src, args)
        try:
            writer = open_writer(
                out.path, rotate_bytes=None if args.rotate_size is None else int(args.rotate_size * 1e6),
                rotate_s=args.rotate_time, overwrite=args.overwrite,
                header=getattr(source, "header", None) or None)
            try:
                n = record(source, writer, stop=stop, duration_s=args.duration, keep=keep)
            finally:
                writer.close()
        finally:
            source.close()
    finally:
        put_back()
    segs = len(getattr(writer, "paths", [out.path]))
    if tally is not None:
        for line in tally.lines():
            print(f"record: machine: {line}", file=sys.stderr)
    if n == 0:  # never an empty recording behind: it would only be refused as "empty file"
        for p in getattr(writer, "paths", [out.path]):
            Path(p).unlink(missing_ok=True)
        why = ("none of the machine's frames arrived" if tally is not None and args.only_machine
               and tally.frames else "nothing arrived")
        print(f"recorded 0 records from {args.source}: {why}, no file written", file=sys.stderr)
        return 0
    print(f"recorded {n} records from {args.source} to {args.out}"
          + (f" ({segs} segments)" if segs > 1 else "")
          + (f"; {tally.frames - n} frames of other traffic not written"
             if tally is not None and args.only_machine and tally.frames > n else ""), file=sys.stderr)
    return 0
