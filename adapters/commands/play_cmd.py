"""``hydrotwin play``: put a CAN recording back on a bus with its original timing (like canplayer)."""

from __future__ import annotations

import signal
import sys
import threading
import time

import can

from ..address import parse_address
from ..can_bus import open_bus
from ..can_recording import open_reader
from ..errors import UserError
from ..recording_base import damage_error

HELP = "Play a CAN recording (.log .log.gz .asc .blf .mf4) onto a bus, in real time or faster."


def add_arguments(p) -> None:
    p.add_argument("file", metavar="FILE", help="CAN recording; rotated segments FILE.001... follow")
    p.add_argument("--to", required=True, metavar="ADDRESS", help="bus, e.g. can:virtual:bench, "
                   "can:socketcan:vcan0, can:udp_multicast:239.74.163.2")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--speed", type=float, default=1.0, metavar="X",
                   help="play X times faster than recorded (default 1)")
    g.add_argument("--fast", action="store_true", help="as fast as the bus takes the frames")


def _install_stop(stop: threading.Event):
    if threading.current_thread() is not threading.main_thread():
        return []
    old = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        old.append((sig, signal.signal(sig, lambda *_: stop.set())))
    return old


def play(reader, bus: can.BusABC, *, speed: float | None = 1.0, stop: threading.Event | None = None,
         send_retry_s: float = 1.0) -> dict:
    """Send the frames of ``reader`` on ``bus``; ``speed`` None = as fast as possible.
    Error frames are not sent (counted). Returns counts."""
    stop = stop or threading.Event()
    sent = skipped = 0
    t0_rec = t0_wall = None
    for msg in reader:
        if stop.is_set():
            break
        if msg.is_error_frame:
            skipped += 1
            continue
        if speed is not None:
            if t0_rec is None:
                t0_rec, t0_wall = msg.timestamp, time.monotonic()
            delay = t0_wall + (msg.timestamp - t0_rec) / speed - time.monotonic()
            if delay > 0 and stop.wait(delay):
                break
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
    return {"sent": sent, "error_frames_skipped": skipped}


def run(args) -> int:
    if not args.fast and not args.speed > 0:
        raise UserError("--speed must be > 0")
    src = parse_address(args.file)
    if src.kind != "file" or src.carries != "can":
        raise UserError(f"{args.file}: not a CAN recording (.log .log.gz .asc .blf .mf4)")
    reader = open_reader(src.path)
    stop = threading.Event()
    old = _install_stop(stop)
    bus = open_bus(args.to)
    t = time.monotonic()
    try:
        counts = play(reader, bus, speed=None if args.fast else args.speed, stop=stop)
    finally:
        bus.shutdown()
        for sig, h in old:
            signal.signal(sig, h)
    print(f"played {counts['sent']} frames from {args.file} to {args.to} in "
          f"{time.monotonic() - t:.2f} s" + (f" ({counts['error_frames_skipped']} error frames not sent)"
                                             if counts["error_frames_skipped"] else ""), file=sys.stderr)
    if reader.damage:
        raise damage_error(reader.damage)
    return 0
