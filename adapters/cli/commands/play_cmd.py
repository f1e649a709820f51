"""``hydrotwin play``: put a recording back on a bus or Zenoh with its original timing.

CAN recordings (.log .log.gz .asc .blf .mf4) go to ``can:...`` by their frame timestamps (like
canplayer), each frame as recorded. With ``--config`` holding a ``[can]`` section the map is
checked before the bus opens, the first seconds of the recording are looked at for the machine's
messages (a warning before playing if none is there), and the end says what was played of each
mapped message at what rate (``MachineTally``); ``--only-machine`` plays just the machine's
frames. Zenoh recordings (.jsonl .jsonl.gz, rotated segments included) go to ``zenoh:...`` by
their receive times ``rt``, payload bytes as recorded. The key each record is put on:

- ``zenoh:a/b/c`` (no wildcard): every record on that key;
- ``zenoh:hydraulics/**`` (wildcards): each record on its recorded key; records whose key is
  outside the expression are skipped (counted);
- ``zenoh:replay/{key}`` or ``zenoh:hydraulics/{machine}/{actuator}-replay/telemetry`` (a
  template): ``{key}`` is the recorded key, ``{machine}``/``{actuator}`` come from a recorded
  telemetry key ``hydraulics/<machine>/<actuator>/telemetry`` (other keys are skipped, counted).
"""

from __future__ import annotations

import sys
import threading
import time
from pathlib import Path

import can

from hydrotwin.adapters.address import check_key_expr, parse_address
from hydrotwin.adapters.can.bus import open_bus
from hydrotwin.adapters.can.recordings import open_reader
from hydrotwin.adapters.cli.twin_options import add_machine_arguments, machine_of
from hydrotwin.adapters.runtime import stop_signals as signals
from hydrotwin.adapters.errors import UserError
from hydrotwin.adapters.runtime.pipeline import Pacer, add_speed_arguments, speed_of
from hydrotwin.adapters.recording_base import Damage, check_recording, damage_error
from hydrotwin.adapters.zenoh.session import (add_wait_arguments, add_zenoh_arguments, options_from_args,
                                              wait_for_subscriber)

HELP = ("Play a recording onto a bus or Zenoh, in real time or faster: CAN (.log .log.gz .asc "
        ".blf .mf4) to can:..., Zenoh (.jsonl .jsonl.gz) to zenoh:<key, expression or template>.")
_TEMPLATE_FIELDS = ("key", "machine", "actuator")
LINGER_S = 0.5  # Zenoh: wait after the last put before closing the session
STOPS_ON_SIGNAL = True  # see hydrotwin.adapters.runtime.stop_signals


def add_arguments(p) -> None:
    p.add_argument("file", metavar="FILE", help="recording; rotated segments FILE.001... follow")
    p.add_argument("--to", required=True, metavar="ADDRESS", help="bus, e.g. can:virtual:bench, "
                   "can:socketcan:vcan0, can:udp_multicast:239.74.163.2; or zenoh:<key> (all records "
                   "on that key), zenoh:<expression> (recorded keys inside it), zenoh:<template> "
                   "({key}, {machine}, {actuator} of the recorded key)")
    add_speed_arguments(p, "play X times faster than recorded (default 1)", "as fast as the bus takes the frames")
    add_machine_arguments(p, "played")
    add_wait_arguments(p)
    add_zenoh_arguments(p)


PREVIEW_S = 5.0  # of the recording looked at for the machine's messages before playing


class _Paced:
    """Records released at their recorded time (``Pacer``) until ``stop``; those ``target``
    gives None for are skipped (counted)."""

    def __init__(self, speed: float | None, stop: threading.Event) -> None:
        self.pacer = Pacer(speed, stop)
        self.stop = stop
        self.skipped = 0

    def each(self, records, t_of, target):
        for rec in records:
            if self.stop.is_set():
                return
            where = target(rec)
            if where is None:
                self.skipped += 1
                continue
            if not self.pacer.wait(t_of(rec)):
                return
            yield rec, where


def play(reader, bus: can.BusABC, *, speed: float | None = 1.0, stop: threading.Event | None = None,
         send_retry_s: float = 1.0, tally=None, only_machine: bool = False) -> dict:
    """Send the frames of ``reader`` on ``bus``; ``speed`` None = as fast as possible.
    Error frames are not sent (counted). ``tally`` (a ``MachineTally``) sees every frame; with
    ``only_machine`` the frames it does not call the machine's are not sent (counted, and not
    waited for). Returns counts."""
    stop = stop or threading.Event()
    paced = _Paced(speed, stop)
    sent = 0
    other = 0

    def target(m):
        nonlocal other
        mine = tally.add(m) if tally is not None else True
        if m.is_error_frame:
            return None
        if only_machine and not mine:
            other += 1
            return None
        return bus

    for msg, _ in paced.each(reader, lambda m: m.timestamp, target):
        deadline = time.monotonic() + send_retry_s
        while True:
            try:
                bus.send(msg, timeout=0.1)
                sent += 1
                break
            except can.CanError as exc:  # a full tx queue: retry a little, then give up
                if time.monotonic() > deadline or stop.is_set():
                    raise UserError(f"cannot send frame {sent + 1}: {exc}") from None
                time.sleep(0.001)
    return {"sent": sent, "error_frames_skipped": paced.skipped - other, "other_skipped": other}


def preview(path: str, machine, seconds: float = PREVIEW_S):
    """A ``MachineTally`` of the recording's first ``seconds`` (damage is left to the play)."""
    from hydrotwin.adapters.can.machine_tally import MachineTally

    tally = MachineTally(machine)
    t0 = None
    for m in open_reader(path):
        t0 = m.timestamp if t0 is None else t0
        if m.timestamp - t0 > seconds:
            break
        tally.add(m)
    return tally


class ZenohKeys:
    """Where each recorded record is put, from the ``--to zenoh:...`` text (see module doc)."""

    def __init__(self, expr: str) -> None:
        self.expr = expr
        self.template = "{" in expr or "}" in expr
        self.wild = not self.template and any(c in expr for c in "*$")
        self._ke = None
        self._cache: dict[str, str | None] = {}
        if self.template:
            import string

            try:
                names = [f for _, f, _, _ in string.Formatter().parse(expr) if f is not None]
            except ValueError as exc:
                raise UserError(f"--to zenoh:{expr}: bad key template ({exc})") from None
            bad = [n for n in names if n not in _TEMPLATE_FIELDS]
            if bad:
                raise UserError(f"--to zenoh:{expr}: unknown template field {{{bad[0]}}} "
                                f"(known: {', '.join('{%s}' % f for f in _TEMPLATE_FIELDS)})")
            self.needs_actuator = any(n in ("machine", "actuator") for n in names)
            if any(c in expr.replace("{key}", "k") for c in "*$"):
                raise UserError(f"--to zenoh:{expr}: a key template may not hold wildcards")
        elif self.wild:
            import zenoh

            self._ke = zenoh.KeyExpr(expr)

    def key_for(self, recorded: str) -> str | None:
        """The key to put ``recorded``'s payload on, or None to skip it."""
        if recorded in self._cache:
            return self._cache[recorded]
        if self.template:
            from hydrotwin.adapters.zenoh.telemetry import actuator_from_key

            fields = {"key": recorded, "machine": "", "actuator": ""}
            act = actuator_from_key(recorded)
            if act is not None:
                fields["machine"], fields["actuator"] = act.split("/", 1)
            if self.needs_actuator and act is None:
                out = None
            else:
                out = self.expr.format(**fields)
                check_key_expr(out, f"zenoh:{self.expr} for key {recorded}")
        elif self.wild:
            import zenoh

            try:
                out = recorded if self._ke.includes(zenoh.KeyExpr(recorded)) else None
            except Exception:  # a recorded key that is no valid key expression
                out = None
        else:
            out = self.expr
        self._cache[recorded] = out
        return out


def zenoh_records(path: str, damage: list[Damage]):
    """The records of a .jsonl recording and its rotated segments; damage appended as met."""
    from hydrotwin.adapters.zenoh.jsonl_recording import JsonlRecordingReader, segment_paths

    for p in segment_paths(path):
        reader = JsonlRecordingReader(p)
        try:
            yield from reader
        finally:
            damage.extend(reader.damage)


def play_zenoh(records, put, keys: ZenohKeys, *, speed: float | None = 1.0,
               stop: threading.Event | None = None) -> dict:
    """Put the payload of each ``ZenohRecord`` with ``put(key, payload)`` at its ``rt`` (scaled
    by ``speed``; None: as fast as possible). Returns counts."""
    stop = stop or threading.Event()
    paced = _Paced(speed, stop)
    sent = 0
    for rec, key in paced.each(records, lambda r: r.rt, lambda r: keys.key_for(r.key)):
        put(key, rec.payload)
        sent += 1
    return {"sent": sent, "skipped": paced.skipped}


def _first_key(path: str, keys: ZenohKeys) -> str | None:
    """The key the first playable record goes to (to wait for a subscriber on it)."""
    for rec in zenoh_records(path, []):
        k = keys.key_for(rec.key)
        if k is not None:
            return k
    return None


def _run_zenoh(args, src) -> int:
    to = parse_address(args.to)
    keys = ZenohKeys(to.key_expr)
    if args.wait_subscriber < 0:
        raise UserError("--wait-subscriber must be >= 0")
    from hydrotwin.adapters.zenoh.telemetry import ZenohTelemetryPublisher

    damage: list[Damage] = []
    stop = threading.Event()
    put_back = signals.install_stop(stop)
    t = time.monotonic()
    try:
        with ZenohTelemetryPublisher(options_from_args(args)) as sink:
            first = _first_key(src.path, keys) if args.wait_subscriber > 0 else None
            if first is not None:
                wait_for_subscriber(sink, first, args, "play")
            counts = play_zenoh(zenoh_records(src.path, damage), sink.put_raw, keys,
                                speed=speed_of(args), stop=stop)
            # closing the session at once can drop puts still queued in its transport (seen on
            # a loaded machine with --fast): give them a moment to leave
            if counts["sent"] and not stop.is_set():
                stop.wait(LINGER_S)
    finally:
        put_back()
    print(f"played {counts['sent']} messages from {args.file} to {args.to} in "
          f"{time.monotonic() - t:.2f} s" + (f" ({counts['skipped']} records with keys outside "
                                             f"{args.to} not sent)" if counts["skipped"] else ""),
          file=sys.stderr)
    print(f"play: {sink.delivery_line()}", file=sys.stderr)
    if damage:
        raise damage_error(damage)
    return 0


def run(args) -> int:
    speed_of(args)  # checked before anything opens
    src = parse_address(args.file)
    to = parse_address(args.to)
    if src.kind != "file":
        raise UserError(f"{args.file}: not a recording file (.log .log.gz .asc .blf .mf4 .jsonl .jsonl.gz)")
    if to.kind == "file":
        raise UserError(f"--to {args.to}: expected a bus (can:...) or zenoh:<key>, not a file")
    if to.kind != src.carries:
        raise UserError(f"--to {args.to}: {args.file} holds {src.carries} traffic, "
                        f"it plays to {src.carries}:... addresses")
    if not Path(src.path).exists():
        raise UserError(f"{args.file}: no such file")
    check_recording(src.path, src.fmt)  # empty or not this format at all: exit 2, not "damaged"
    machine = machine_of(args, src.carries)  # a bad map: one line, before the bus opens
    if src.carries == "zenoh":
        return _run_zenoh(args, src)
    tally = None
    if machine is not None:
        from hydrotwin.adapters.can.machine_tally import MachineTally

        if preview(src.path, machine).mapped_frames == 0:
            print(f"play: warning: none of the machine's messages ({', '.join(machine.messages)}) in "
                  f"the first {PREVIEW_S:g} s of {args.file}"
                  + ("; nothing of it to play so far" if args.only_machine else ""), file=sys.stderr)
        tally = MachineTally(machine)
    reader = open_reader(src.path)
    stop = threading.Event()
    put_back = signals.install_stop(stop)
    bus = open_bus(args.to)
    t = time.monotonic()
    try:
        counts = play(reader, bus, speed=speed_of(args), stop=stop, tally=tally,
                      only_machine=args.only_machine)
    finally:
        bus.shutdown()
        put_back()
    notes = [f"{counts['error_frames_skipped']} error frames not sent"] if counts["error_frames_skipped"] else []
    if counts["other_skipped"]:
        notes.append(f"{counts['other_skipped']} frames of other traffic not sent")
    print(f"played {counts['sent']} frames from {args.file} to {args.to} in "
          f"{time.monotonic() - t:.2f} s" + (f" ({'; '.join(notes)})" if notes else ""), file=sys.stderr)
    if tally is not None:
        for line in tally.lines(speed_of(args)):
            print(f"play: machine: {line}", file=sys.stderr)
    if reader.damage:
        raise damage_error(reader.damage)
    return 0
