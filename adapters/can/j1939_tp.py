"""J1939 transport protocol (SAE J1939-21 5.10), receive side, as a passive listener.

A parameter group longer than 8 bytes (9..1785) travels as a connection-management frame
(TP.CM, PGN 0xEC00) followed by numbered data frames (TP.DT, PGN 0xEB00: byte 0 the sequence
number 1..n, then 7 data bytes, the last packet padded with 0xFF):

- BAM (control byte 0x20) to the global address: the packets follow without handshake;
- RTS/CTS (0x10 / 0x11) between two ECUs: the receiver's CTS names how many packets may follow
  and from which sequence number (a retransmission request names an earlier one; 0 packets
  holds the connection), its EoMA (0x13) closes it; either side may send an abort (0xFF).

We only listen (nothing is ever sent): a transfer is reassembled from what is seen on the bus
and given out once all its packets are in, as one message with the id it would have as a single
frame (the TP.CM's priority, the PGN, for PDU1 the destination, the sender's address). What
does not complete is counted by reason (``failures``): aborted (by its reason code), incomplete
(timeout: T1 750 ms between BAM packets, T2/T3 1250 ms in a connection; superseded by a new
announcement; closed by EoMA before all data was seen; the end of the data), out of order (a
BAM packet not the next one, a connection's packet outside the window its CTS opened), a
packet outside any transfer, an announcement that contradicts itself.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

TP_CM = 0xEC00
TP_DT = 0xEB00
BAM, RTS, CTS, EOMA, ABORT = 0x20, 0x10, 0x11, 0x13, 0xFF
GLOBAL = 0xFF
MAX_BYTES = 1785           # 255 packets of 7 bytes
T1_S = 0.75                # BAM: most time between two packets
T2_S = 1.25                # connection: most time to the next packet after a CTS (T3: to the CTS)

# J1939-21 Table 7 (connection abort reasons)
ABORT_REASONS = {
    1: "already in a connection", 2: "resources needed elsewhere", 3: "timeout",
    4: "CTS while data transfer in progress", 5: "retransmit limit reached",
    6: "unexpected data transfer packet", 7: "bad sequence number", 8: "duplicate sequence number",
    9: "message size above 1785 bytes",
}


@dataclass(frozen=True)
class Reassembled:
    """One complete transfer: the id it would carry as a single frame, its bytes."""

    t_s: float             # time of its last data packet
    frame_id: int          # 29-bit: priority, PGN (PDU1: destination in PS), source address
    data: bytes
    pgn: int
    source: int
    destination: int
    mode: str              # "bam" or "cmdt"


@dataclass
class _Session:
    mode: str
    pgn: int
    size: int
    packets: int
    priority: int
    last_t: float
    buf: bytearray
    have: list[bool]
    next_seq: int = 1              # BAM: the one packet that may come; CMDT: the window's next
    window_end: int = 0            # CMDT: last sequence number the latest CTS allows (0: none yet)
    disordered: bool = False
    done: bool = False
    got: int = 0


def _pgn_bytes(d: bytes) -> int:
    return d[5] | (d[6] << 8) | (d[7] << 16) if len(d) >= 8 else -1


class TpReassembler:
    """Reassemble BAM and RTS/CTS transfers from TP.CM and TP.DT frames fed in time order.

    ``feed(t, frame_id, data)`` takes one TP frame (29-bit id) and returns the transfer it
    completes, or None. ``expire(t)`` closes what timed out by ``t``; ``finish()`` what is open
    at the end. ``completed`` counts finished transfers by mode, ``failures`` the rest by
    reason (see the module docstring)."""

    def __init__(self) -> None:
        self.sessions: dict[tuple[int, int], _Session] = {}  # (sender, destination)
        self.completed: Counter = Counter()
        self.failures: Counter = Counter()

    # ---------------------------------------------------------------- bookkeeping
    def _fail(self, reason: str) -> None:
        self.failures[reason] += 1

    def _close(self, key, reason: str | None) -> None:
        s = self.sessions.pop(key, None)
        if s is not None and not s.done and reason is not None:
            self._fail(reason)

    def expire(self, t: float) -> None:
        for key, s in list(self.sessions.items()):
            limit = T1_S if s.mode == "bam" else T2_S
            if t - s.last_t > limit:
                self._close(key, "incomplete (timeout)")

    def finish(self) -> None:
        for key in list(self.sessions):
            self._close(key, "incomplete (end of data)")

    # ---------------------------------------------------------------- frames
    def feed(self, t: float, frame_id: int, data: bytes) -> Reassembled | None:
        pf = (frame_id >> 16) & 0xFF
        sa, da = frame_id & 0xFF, (frame_id >> 8) & 0xFF
        pgn = (frame_id >> 8) & 0x3FF00
        self.expire(t)
        if pgn == TP_CM and pf < 240:
            self._cm(t, frame_id, sa, da, bytes(data))
            return None
        if pgn == TP_DT and pf < 240:
            return self._dt(t, sa, da, bytes(data))
        raise ValueError(f"0x{frame_id:08X} is not a J1939 TP.CM or TP.DT frame")

    def _announce(self, t, frame_id, sa, da, d: bytes, mode: str) -> None:
        key = (sa, da)
        if key in self.sessions:  # a new transfer between the same two: the old one is gone
            self._close(key, "incomplete (superseded)")
        size, n, pgn = d[1] | (d[2] << 8), d[3], _pgn_bytes(d)
        if not 9 <= size <= MAX_BYTES or n != -(-size // 7) or pgn < 0:
            self._fail("bad announcement")
            return
        self.sessions[key] = _Session(mode, pgn, size, n, (frame_id >> 26) & 0x7, t,
                                      bytearray(b"\xff" * (7 * n)), [False] * n,
                                      window_end=n if mode == "bam" else 0)

    def _cm(self, t, frame_id, sa, da, d: bytes) -> None:
        if len(d) < 8:
            self._fail("bad announcement")
            return
        ctrl = d[0]
        if ctrl == BAM:
            self._announce(t, frame_id, sa, da, d, "bam")  # to the global address (0xFF)
        elif ctrl == RTS:
            if da == GLOBAL:
                self._fail("bad announcement")  # RTS is never global
                return
            self._announce(t, frame_id, sa, da, d, "cmdt")
        elif ctrl == CTS:  # from the receiver (sa) to the originator (da)
            s = self.sessions.get((da, sa))
            if s is None or s.mode != "cmdt" or s.pgn != _pgn_bytes(d):
                return  # a CTS for a transfer we did not see announced: nothing to follow
            s.last_t = t
            count, nxt = d[1], d[2]
            if count:  # else: hold the connection open
                s.next_seq, s.window_end = nxt, min(s.packets, nxt + count - 1)
        elif ctrl == EOMA:
            key = (da, sa)
            s = self.sessions.get(key)
            if s is not None and s.pgn == _pgn_bytes(d):
                self._close(key, "incomplete (EoMA before all data seen)")
        elif ctrl == ABORT:  # from either side
            pgn = _pgn_bytes(d)
            for key in ((sa, da), (da, sa)):
                s = self.sessions.get(key)
                if s is not None and s.pgn == pgn:
                    del self.sessions[key]
                    if not s.done:
                        code = d[1]
                        self._fail(f"aborted ({code}: {ABORT_REASONS.get(code, 'reason not identified')})")
                    break
        else:
            self._fail("unknown TP.CM control byte")

    def _dt(self, t, sa, da, d: bytes) -> Reassembled | None:
        key = (sa, da)
        s = self.sessions.get(key)
        if s is None or s.done or len(d) < 2:
            self._fail("packet outside a transfer")
            return None
        seq = d[0]
        s.last_t = t
        if s.mode == "bam":
            if seq != s.next_seq:  # J1939-21: BAM packets come in order; a receiver drops the rest
                self._close(key, "out of order")
                return None
        elif not s.next_seq <= seq <= s.window_end:  # outside what the CTS asked for: ignored
            if not s.disordered:
                s.disordered = True
                self._fail("out of order")
            return None
        s.next_seq = seq + 1
        chunk = d[1:8]
        s.buf[7 * (seq - 1): 7 * (seq - 1) + len(chunk)] = chunk
        if not s.have[seq - 1]:
            s.have[seq - 1] = True
            s.got += 1
        if s.got < s.packets:
            return None
        s.done = True
        if s.mode == "bam":
            del self.sessions[key]  # nothing more comes for it
        # CMDT: kept until its EoMA (or a timeout, counted as nothing: it is complete)
        self.completed[s.mode] += 1
        ps = da if ((s.pgn >> 8) & 0xFF) < 240 else 0
        fid = (s.priority << 26) | ((s.pgn | ps) << 8) | sa
        return Reassembled(t, fid, bytes(s.buf[:s.size]), s.pgn, sa, da, s.mode)
