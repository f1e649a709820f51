"""What a bus or a recording carries of a machine's mapped messages, frame by frame (for
``record --config`` and ``play --config``): frames and rate of each mapped message per source,
the mapped messages never seen, other traffic; and which frames are the machine's.

Matching is the decoder's (``machine_decoder``): J1939 by PGN whatever the priority (PDU1
whatever the destination), the source address naming the sender; otherwise the exact id. A
multi-packet group (J1939 TP.CM/TP.DT, BAM or RTS/CTS) counts as one message of its PGN once
reassembled; its transport frames are the machine's when they carry a mapped PGN.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

from hydrotwin.adapters.can.j1939_tp import TP_CM, TP_DT, TpReassembler
from hydrotwin.adapters.can.machine import MachineMap

RATE_MIN_HZ, RATE_MAX_HZ = 10.0, 1000.0  # the rates the twin is checked at


def _pgn(fid: int) -> int:
    pgn = (fid >> 8) & 0x3FFFF
    return pgn & 0x3FF00 if ((fid >> 16) & 0xFF) < 240 else pgn


@dataclass
class _Seen:
    frames: int = 0
    first_t: float = 0.0
    last_t: float = 0.0
    multi_packet: int = 0   # of which reassembled from J1939 transport frames


class MachineTally:
    """Count frames of ``machine``'s mapped messages as they pass (``add``); ``lines()`` says
    what was seen. ``add`` returns whether the frame is the machine's (mapped, or transport of
    a mapped PGN)."""

    def __init__(self, machine: MachineMap) -> None:
        self.machine = machine
        self.j1939 = machine.j1939
        self.by_key: dict[int, str] = {}
        for name in machine.messages:
            m = machine.db.get_message_by_name(name)
            self.by_key[_pgn(m.frame_id) if self.j1939 else m.frame_id] = name
        self.extended = {n: bool(machine.db.get_message_by_name(n).is_extended_frame)
                         for n in machine.messages}
        self.tp = TpReassembler() if self.j1939 and not {TP_CM, TP_DT} & set(self.by_key) else None
        self.seen: dict[tuple[str, int], _Seen] = {}
        self.other = 0
        self.other_ids: Counter = Counter()
        self.frames = 0

    def _count(self, name: str, src: int, t: float, multi: bool) -> None:
        s = self.seen.get((name, src))
        if s is None:
            s = self.seen[(name, src)] = _Seen(first_t=t)
        s.frames += 1
        s.last_t = t
        s.multi_packet += multi

    def add(self, msg) -> bool:
        """One ``can.Message``; True if it is one of the machine's frames."""
        self.frames += 1
        if msg.is_error_frame or msg.is_remote_frame:
            return False
        fid = msg.arbitration_id
        ext = bool(msg.is_extended_id)
        if self.j1939 and ext:
            key, src = _pgn(fid), fid & 0xFF
        else:
            key, src = (fid, 1) if not self.j1939 else (-1, 0)
        if self.tp is not None and key in (TP_CM, TP_DT):
            return self._transport(msg, fid, key)
        name = self.by_key.get(key)
        if name is None or self.extended[name] != ext:
            self.other += 1
            self.other_ids[f"0x{fid:08X}" if ext else f"0x{fid:03X}"] += 1
            return False
        self._count(name, src, float(msg.timestamp), False)
        return True

    def _transport(self, msg, fid: int, key: int) -> bool:
        sa, da = fid & 0xFF, (fid >> 8) & 0xFF
        data = bytes(msg.data)
        if key == TP_CM:
            # every TP.CM names its PGN in bytes 5..7 (BAM, RTS, CTS, EoMA, abort)
            mine = len(data) >= 8 and (data[5] | data[6] << 8 | data[7] << 16) in self.by_key
        else:
            s = self.tp.sessions.get((sa, da))
            mine = s is not None and s.pgn in self.by_key
        done = self.tp.feed(float(msg.timestamp), fid, data)
        if done is not None and done.pgn in self.by_key:
            self._count(self.by_key[done.pgn], done.source, done.t_s, True)
        if not mine:
            self.other += 1
            self.other_ids[f"0x{fid:08X}"] += 1
        return mine

    def rate_hz(self, name: str, src: int) -> float | None:
        s = self.seen[(name, src)]
        span = s.last_t - s.first_t
        return (s.frames - 1) / span if s.frames > 1 and span > 0 else None

    def lines(self, speed: float | None = 1.0) -> list[str]:
        """What was seen, one line each: mapped messages with their rate (of the frames'
        timestamps; played ``speed`` times faster, the bus saw it that much faster), the
        ones never seen, rates outside 10 Hz..1 kHz, other traffic."""
        if self.tp is not None:
            self.tp.finish()  # what is still open is incomplete
        out = []
        name_of = self.machine.actuator_name
        for (name, src), s in sorted(self.seen.items()):
            r = self.rate_hz(name, src)
            who = name_of(src) if self.j1939 else "the machine"
            single = s.frames - s.multi_packet
            parts = ([f"{single} frames"] if single else []) + (
                [f"{s.multi_packet} multi-packet messages"] if s.multi_packet else [])
            line = f"{name} from {who}: {' and '.join(parts)}"
            if r is not None:
                line += f", {r:.4g} Hz"
                if speed and speed != 1.0:
                    line += f" ({r * speed:.4g} Hz on the bus at --speed {speed:g})"
                if not RATE_MIN_HZ * 0.97 <= r <= RATE_MAX_HZ * 1.03:
                    line += f" (outside the {RATE_MIN_HZ:g} Hz..{RATE_MAX_HZ / 1000:g} kHz the twin is checked at)"
            out.append(line)
        missing = [n for n in self.machine.messages if not any(k[0] == n for k in self.seen)]
        if missing:
            out.append("not seen: " + ", ".join(missing)
                       + (" (none of the machine's messages: another bus, or ids not as the DBC has them?)"
                          if len(missing) == len(self.machine.messages) else ""))
        if self.other:
            out.append(f"other traffic: {self.other} frames ({len(self.other_ids)} ids)")
        if self.tp is not None and self.tp.failures:
            out.append("j1939 tp: " + ", ".join(f"{k} {v}" for k, v in sorted(self.tp.failures.items())))
        return out

    @property
    def mapped_frames(self) -> int:
        return sum(s.frames for s in self.seen.values())
