"""The virtual bench's frames in a machine's own layout (``hydrotwin bench --config machine.toml``).

Each mapped message is sent at its DBC cycle time (``GenMsgCycleTime``, default 10 ms) from the
bench's 1 ms samples, encoded by cantools (raw values, so a NaN or flagged reading is the J1939
error indicator 0xFE.. where the field has room, and a signal the map does not use is "not
available" 0xFF..). No counters. The scenario's frame faults hit a message by what it carries
(lost: not sent; wrong length: its first 6 bytes). Optional timestamp jitter and other ECUs' traffic (engine
EEC1 at 100 Hz, CCVS at 10 Hz, random payloads) make it look like a real bus.
"""

from __future__ import annotations

import math

import can
import numpy as np

from hydrotwin.adapters.can.machine import MachineMap
from hydrotwin.adapters.runtime.sinks import CanTwinStateSink

# other ECUs on a construction machine's bus (J1939 ids, source address 0x00 = engine)
ENGINE_TRAFFIC = ((0x0CF00400, 10), (0x18FEF100, 100), (0x18FEEE00, 1000))  # (id, period ms)


def _raw_range(sig) -> tuple[int, int]:
    n = int(sig.length)
    lo_t, hi_t = (-(1 << (n - 1)), (1 << (n - 1)) - 1) if sig.is_signed else (0, (1 << n) - 1)
    sc, off = float(sig.scale), float(sig.offset)
    lo = lo_t if sig.minimum is None else max(lo_t, math.ceil((float(sig.minimum) - off) / sc - 1e-6))
    hi = hi_t if sig.maximum is None else min(hi_t, math.floor((float(sig.maximum) - off) / sc + 1e-6))
    return lo, hi


class MachineEncoder:
    """Bench chunks -> ``can.Message``s of one actuator (J1939 source address ``sa``)."""

    def __init__(self, machine: MachineMap, start_time: float = 0.0, sa: int | None = None,
                 jitter_s: float = 0.0, other_traffic: bool = False, seed: int = 0,
                 fd: bool = False) -> None:
        self.machine = machine
        self.start_time = float(start_time)
        self.jitter_s = float(jitter_s)
        self.other = other_traffic
        self.fd = fd
        self._rng = np.random.default_rng([seed, 0x1939])
        if sa is None:
            sa = next(iter(machine.actuators), 0x21) if machine.j1939 else None
        self.msgs = []
        for name in machine.messages:
            msg = machine.db.get_message_by_name(name)
            fid = int(msg.frame_id)
            if machine.j1939 and sa is not None:
                fid = (fid & ~0xFF) | sa
            period_ms = int(msg.cycle_time or 10)
            cols = [(s, msg.get_signal_by_name(s.signal)) for s in machine.signals if s.message == name]
            mapped = {sig.name for _, sig in cols}
            rest = {}
            for sig in msg.signals:
                if sig.name in mapped:
                    continue
                if sig.is_multiplexer:
                    rest[sig.name] = 0
                else:
                    rest[sig.name] = ((1 << sig.length) - 1) if machine.j1939 and not sig.is_signed else 0
            # the bench's frame faults hit a message by what it carries (pressure, motion, drive)
            groups = [0 if s.column < 3 else 1 if s.column < 6 else 2 for s, _ in cols]
            self.msgs.append((msg, fid, period_ms, cols, rest, min(groups)))
        self.frames = 0
        self.lost = 0
        self.wrong_length = 0

    def _raw(self, s, sig, v: float, bad: bool) -> int:
        lo, hi = _raw_range(sig)
        if bad or not math.isfinite(v):
            if self.machine.j1939 and not sig.is_signed and sig.length >= 8:
                return 0xFE << (sig.length - 8)  # error indicator
            return 0
        phys = (v - s.offset) / s.factor
        return int(min(hi, max(lo, round((phys - float(sig.offset)) / float(sig.scale)))))

    def encode(self, chunk) -> tuple[list[can.Message], list[int]]:
        """The frames of ``chunk`` (1 ms samples, ``seq`` from 0) in send order, and the chunk
        row of each."""
        out: list[tuple[float, int, can.Message]] = []
        seq = chunk.seq.tolist()
        for i, sq in enumerate(seq):
            t = self.start_time + float(chunk.t_s[i])
            for msg, fid, period, cols, rest, group in self.msgs:
                if sq % period:
                    continue
                if chunk.lost[i, group]:
                    self.lost += 1
                    continue
                raw = dict(rest)
                for s, sig in cols:
                    raw[sig.name] = self._raw(s, sig, float(chunk.values[i, s.column]),
                                              bool(chunk.faulty[i, s.column]))
                data = msg.encode(raw, scaling=False, strict=False, padding=True)
                if chunk.bad_length[i, group]:
                    data = data[:6]  # the bench's wrong-length fault (as the contract's WRONG_DLC)
                    self.wrong_length += 1
                tj = t + (self._rng.uniform(-self.jitter_s, self.jitter_s) if self.jitter_s else 0.0)
                out.append((tj, i, can.Message(timestamp=tj, arbitration_id=fid, data=data,
                                               is_extended_id=bool(msg.is_extended_frame),
                                               is_fd=self.fd or len(data) > 8)))
            if self.other:
                for fid, period in ENGINE_TRAFFIC:
                    if sq % period == 3:
                        d = self._rng.integers(0, 256, 8, dtype=np.uint8).tobytes()
                        out.append((t + 3e-4, i, can.Message(timestamp=t + 3e-4, arbitration_id=fid,
                                                             data=d, is_extended_id=True)))
        self.frames += len(out)
        return [m for _, _, m in out], [r for _, r, _ in out]

    def finish(self) -> tuple[list, list[int]]:
        return [], []


def machine_resolutions(machine: MachineMap) -> dict[str, float]:
    """SI resolution of each mapped channel (the bench's sensors quantise to it)."""
    from hydrotwin.twin.sample import SENSORS

    out = {}
    for s in machine.signals:
        sig = machine.db.get_message_by_name(s.message).get_signal_by_name(s.signal)
        out[SENSORS[s.column]] = abs(float(sig.scale) * s.factor)
    return out


# --------------------------------------------------------------------------- TWIN_STATE out

TWIN_STATE_PGN = 0xFF48  # J1939 without a mapped message: our TWIN_STATE layout on this PGN


def twin_state_frame(machine: MachineMap, actuator: str, leak_40c: float, eta_v: float,
                     eta_m: float, flags: int, seq: int = 0, timestamp: float = 0.0) -> can.Message | None:
    """TWIN_STATE of one actuator in the machine's layout: the mapped message (J1939: from our
    source address), else our contract's payload on J1939 PGN 0xFF48 from our source address,
    else our contract's 11-bit id of node n. None for an actuator the machine has no key for."""
    key = actuator_key(machine, actuator)
    if key is None:
        return None
    if machine.twin_state is not None:
        mname, pairs = machine.twin_state
        msg = machine.db.get_message_by_name(mname)
        vals = {"leak_coeff_40c": leak_40c, "eta_v": eta_v, "eta_m": eta_m, "flags": flags}
        raw = {}
        for sig in msg.signals:
            raw[sig.name] = ((1 << sig.length) - 1) if machine.j1939 and not sig.is_signed else 0
        for fld, sname in pairs:
            sig = msg.get_signal_by_name(sname)
            v = vals[fld]
            if fld != "flags" and not math.isfinite(v):
                continue  # not available
            lo, hi = _raw_range(sig)
            raw[sname] = int(min(hi, max(lo, round((float(v) - float(sig.offset)) / float(sig.scale)))))
        data = msg.encode(raw, scaling=False, strict=False, padding=True)
        fid = int(msg.frame_id)
        if machine.j1939:
            fid = (fid & ~0xFF) | machine.source_address
        return can.Message(timestamp=timestamp, arbitration_id=fid, data=data,
                           is_extended_id=bool(msg.is_extended_frame))
    from hydrotwin.adapters.can.codec import TwinState, encode_twin_state

    def fin(x):
        return x if x is not None and math.isfinite(x) else math.nan
    st = TwinState(fin(leak_40c), fin(eta_v), fin(eta_m), flags, seq)
    if machine.j1939:
        m = encode_twin_state(st, 1, timestamp)
        return can.Message(timestamp=timestamp, arbitration_id=(6 << 26) | (TWIN_STATE_PGN << 8)
                           | machine.source_address, data=m.data, is_extended_id=True)
    return encode_twin_state(st, key, timestamp)


def actuator_key(machine: MachineMap, actuator: str) -> int | None:
    """Source address (J1939) or node of an actuator name (reverse of ``actuator_name``)."""
    for k, v in machine.actuators.items():
        if v == actuator:
            return k
    prefix = "sa" if machine.j1939 else "node"
    if actuator.startswith(prefix):
        try:
            return int(actuator[len(prefix):], 16 if machine.j1939 else 10)
        except ValueError:
            return None
    return None


class MachineTwinStateSink(CanTwinStateSink):
    """``CanTwinStateSink`` for a machine's own layout (10 Hz per actuator)."""

    def __init__(self, machine: MachineMap, bus, period_s: float = 0.1, owns_bus: bool = True) -> None:
        super().__init__(bus, period_s, owns_bus)
        self.machine = machine

    def frame(self, o, seq: int):
        e = o.estimate
        return twin_state_frame(self.machine, o.actuator, e.leak_coeff_40c, e.eta_v, e.eta_m, o.flags, seq)
