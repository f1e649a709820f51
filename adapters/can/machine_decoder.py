"""Decode a machine's own CAN traffic (its DBC and a signal map) into the twin's samples.

cantools is the source of truth for the layout: each mapped signal's start bit, length, byte
order, sign, float-ness, scale, offset, range and multiplexer come from the database, and are
turned into numpy bit extraction per message id (checked against ``cantools`` on random frames
when built; a layout the numpy path does not reproduce is decoded by cantools frame by frame).

J1939 (``j1939 = true``): a 29-bit id matches a mapped message by its PGN whatever the priority
(and, for PDU1, whatever the destination); the source address names the actuator. Otherwise ids
match exactly and the machine is one actuator (``node1``). Multi-packet groups (TP.CM/TP.DT,
BAM and RTS/CTS) are reassembled by ``j1939_tp`` and decoded like single frames (failed
transfers counted ``j1939 tp <reason>``); the transport frames are not other traffic.

No counters: the sample clock is the fastest mapped message of each actuator, its period read
from the first ``PROBE_S`` of data (each channel's own update period too). Sample k is that
message's k-th slot (a frame ``dt`` after the last one advances ``round(dt / P)`` slots, so a
lost frame leaves a gap, counted ``lost_samples``, and jitter below P/2 changes nothing); every
channel is the latest reading of its signal at the slot's end (the clock frame + P/2), held for
at most 1.5 of its own periods (a slower message is held, like the built-in contract's
100 Hz HYD_DRIVE). Frames are sorted by time and a sample is made only once ``REORDER_S`` of
later data has arrived, so reordering by a few ms changes nothing. The clock message's own
channels are read from the clock frame itself. With ``counter = "MESSAGE.SIGNAL"`` (optional)
that message is the clock and its counter's steps number the samples instead (frames in arrival
order; a wrap hidden in an outage is sized by the time gap), so any jitter is harmless. Other
traffic is counted by id (``other traffic 0x...``), never an error.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

from hydrotwin.twin.sample import SENSORS, Sample, SampleColumns, samples_from_columns

from hydrotwin.adapters.can.j1939_tp import TP_CM, TP_DT, TpReassembler
from hydrotwin.adapters.can.machine import MachineMap

N_CH = len(SENSORS)
PROBE_S = 2.0          # data of an actuator read before its rates are settled
REORDER_S = 0.005      # frames may arrive this much out of time order
NICE_PERIODS_S = (1e-3, 2e-3, 2.5e-3, 4e-3, 5e-3, 1e-2, 2e-2, 2.5e-2, 5e-2, 0.1, 0.2, 0.5, 1.0)
WIDTH = 64             # CAN FD: up to 64 data bytes
FLAG_EXTENDED, FLAG_REMOTE, FLAG_ERROR, FLAG_FD = 1, 2, 4, 8  # as in frame_batch


def pgn_of(frame_id):
    """J1939 PGN of 29-bit ids (scalar or array): PDU1 (PF < 240) drops the destination byte."""
    fid = np.asarray(frame_id, dtype=np.int64)
    pf = (fid >> 16) & 0xFF
    pgn = (fid >> 8) & 0x3FFFF
    out = np.where(pf < 240, pgn & 0x3FF00, pgn)
    return int(out) if out.ndim == 0 else out


def snap_period(p: float) -> float:
    """A measured period snapped to a round one within 3 % (jitter), else to the microsecond."""
    for c in NICE_PERIODS_S:
        if abs(p / c - 1.0) < 0.03:
            return c
    return round(p, 6)


# --------------------------------------------------------------------------- signal extraction

class _Field:
    """numpy extraction of one cantools signal: raw integers (or floats) from data[N, WIDTH]."""

    def __init__(self, sig) -> None:
        self.sig = sig
        self.length = int(sig.length)
        self.signed = bool(sig.is_signed)
        self.is_float = bool(getattr(sig, "is_float", False))
        self.scale = float(sig.scale)
        self.offset = float(sig.offset)
        self.minimum = None if sig.minimum is None else float(sig.minimum)
        self.maximum = None if sig.maximum is None else float(sig.maximum)
        start, n = int(sig.start), self.length
        if sig.byte_order == "little_endian":
            self.first = start // 8
            self.last = (start + n - 1) // 8
            self.shift = start % 8
            self.big = False
        else:  # Motorola: start is the MSB; count bits MSB-first through the bytes
            pos_msb = (start // 8) * 8 + (7 - start % 8)
            pos_lsb = pos_msb + n - 1
            self.first, self.last = start // 8, pos_lsb // 8
            self.shift = 7 - pos_lsb % 8
            self.big = True
        self.need = self.last + 1  # data bytes the frame must hold
        self.ok = n <= 64 and self.last - self.first <= 8 and self.shift + n <= 72

    def raw(self, data: np.ndarray) -> np.ndarray:
        nb = self.last - self.first + 1
        cols = data[:, self.first:self.last + 1].astype(np.uint64)
        acc = np.zeros(len(data), np.uint64)
        if nb <= 8:
            for i in range(nb):
                b = cols[:, i] if not self.big else cols[:, nb - 1 - i]
                acc |= b << np.uint64(8 * i)
            acc >>= np.uint64(self.shift)
        else:  # 9 bytes: an unaligned 64-bit field; drop the shifted-out byte first
            lo = cols[:, 0] if not self.big else cols[:, 8]
            rest = cols[:, 1:] if not self.big else cols[:, :8][:, ::-1]
            for i in range(8):
                acc |= rest[:, i] << np.uint64(8 * i)
            acc = (acc << np.uint64(8 - self.shift)) | (lo >> np.uint64(self.shift))
        if self.length < 64:
            acc &= np.uint64((1 << self.length) - 1)
        if self.is_float:
            with np.errstate(invalid="ignore"):  # random bits may be NaN patterns
                return (acc.astype(np.uint32).view(np.float32).astype(float) if self.length == 32
                        else acc.view(np.float64).copy())
        if self.signed:
            r = acc.astype(np.int64)
            if self.length < 64:
                r = np.where(r >= (1 << (self.length - 1)), r - (1 << self.length), r)
            return r
        return acc

    def physical(self, raw: np.ndarray) -> np.ndarray:
        return raw.astype(float) * self.scale + self.offset


@dataclass
class _Channel:
    column: int
    field: _Field
    factor: float
    offset: float
    mux: tuple[_Field, tuple[int, ...]] | None  # (multiplexer field, ids) if multiplexed


class _Message:
    """One mapped DBC message: its match key and the channels it carries."""

    def __init__(self, msg, machine: MachineMap, mapped) -> None:
        self.msg = msg
        self.name = msg.name
        self.frame_id = int(msg.frame_id)
        self.extended = bool(msg.is_extended_frame)
        self.key = int(pgn_of(self.frame_id)) if machine.j1939 else self.frame_id
        self.channels: list[_Channel] = []
        for m in mapped:
            sig = msg.get_signal_by_name(m.signal)
            mux = None
            if sig.multiplexer_ids:
                mux = (_Field(msg.get_signal_by_name(sig.multiplexer_signal)),
                       tuple(int(i) for i in sig.multiplexer_ids))
            self.channels.append(_Channel(m.column, _Field(sig), m.factor, m.offset, mux))
        self.need = max(c.field.need for c in self.channels)
        self.numpy_ok = all(c.field.ok for c in self.channels) and self._self_check()

    def _self_check(self, n: int = 64) -> bool:
        """The numpy decode equals cantools' on random frames (cantools is the reference):
        random bytes, plus frames cantools encodes from random raw values of every multiplexer
        page, so each multiplexed signal is checked where it is present."""
        rng = np.random.default_rng(self.frame_id)
        L = self.msg.length
        W = max(WIDTH, L)  # a J1939 multi-packet group may be up to 1785 bytes
        rows = [rng.integers(0, 256, W, dtype=np.uint8) for _ in range(n)]
        pages = {i for c in self.channels if c.mux for i in c.mux[1]}
        for page in sorted(pages):
            for _ in range(16):
                raw = {}
                for sig in self.msg.signals:
                    k = int(rng.integers(0, 1 << min(sig.length, 62)))
                    raw[sig.name] = (k - (1 << (sig.length - 1)) if sig.is_signed else k) if not sig.is_float else 0
                    if sig.is_multiplexer:
                        raw[sig.name] = page
                try:
                    b = self.msg.encode(raw, scaling=False, strict=False, padding=True)
                except Exception:
                    continue
                row = np.zeros(W, np.uint8)
                row[:len(b)] = np.frombuffer(b, np.uint8)
                rows.append(row)
        data = np.array(rows)
        ref = []
        for row in data:
            try:
                ref.append(self.msg.decode(bytes(row[:L]), decode_choices=False, scaling=False,
                                           allow_truncated=True))
            except Exception:  # a multiplexer value the database does not list
                ref.append(None)
        for c in self.channels:
            mine = c.field.raw(data)
            present = (np.ones(len(data), bool) if c.mux is None
                       else np.isin(c.mux[0].raw(data).astype(np.int64), c.mux[1]))
            for i in range(len(data)):
                if ref[i] is None:
                    if present[i]:
                        return False
                    continue
                r = ref[i].get(c.field.sig.name)
                if not present[i]:
                    if r is not None:
                        return False
                    continue
                if r is None:
                    return False
                a, b = float(r), float(mine[i])
                if not (a == b or (math.isnan(a) and math.isnan(b))):
                    return False
        return True

    def decode(self, data: np.ndarray, dlc: np.ndarray, j1939: bool, rej: Counter
               ) -> list[tuple[int, np.ndarray, np.ndarray, np.ndarray]]:
        """Per channel: (column, row mask of frames carrying it, SI values, faulty)."""
        out = []
        short = dlc < self.need
        if short.any():
            rej["short_frame"] += int(short.sum())
        if not self.numpy_ok:
            return self._decode_cantools(data, dlc, rej)
        for c in self.channels:
            f = c.field
            raw = f.raw(data)
            ok = ~short & (dlc >= f.need)
            if c.mux is not None:
                ok &= np.isin(c.mux[0].raw(data).astype(np.int64), c.mux[1])
            phys = f.physical(raw)
            bad = np.zeros(len(raw), bool)
            if j1939 and not f.signed and not f.is_float and f.length >= 8:
                top = raw.astype(np.int64) >> (f.length - 8)
                bad = top == 0xFE              # J1939 error indicator: the sensor says faulty
                phys[(top == 0xFF) | bad] = np.nan  # 0xFF..: not available
            out.append((c.column, ok, phys, bad))
        return out

    def _decode_cantools(self, data, dlc, rej):
        n = len(data)
        cols = []
        for c in self.channels:
            vals = np.full(n, np.nan)
            ok = np.zeros(n, bool)
            for i in range(n):
                if dlc[i] < self.need:
                    continue
                try:
                    d = self.msg.decode(bytes(data[i, :int(dlc[i])]), decode_choices=False,
                                        allow_truncated=True)
                except Exception:
                    rej["bad_frame"] += 1
                    continue
                v = d.get(c.field.sig.name)
                if v is not None:
                    ok[i], vals[i] = True, float(v)
            cols.append((c.column, ok, vals, np.zeros(n, bool)))
        return cols

    def to_si(self, col: int, phys: np.ndarray, rej: Counter) -> np.ndarray:
        c = next(ch for ch in self.channels if ch.column == col)
        f = c.field
        if f.minimum is not None and f.maximum is not None and f.minimum < f.maximum:
            eps = 1e-9 * max(1.0, abs(f.maximum), abs(f.minimum))
            out = (phys < f.minimum - eps) | (phys > f.maximum + eps)
            if out.any():
                rej["out_of_range"] += int(out.sum())
                phys = np.where(out, np.nan, phys)
        return phys * c.factor + c.offset


# --------------------------------------------------------------------------- per actuator

@dataclass(frozen=True)
class Rates:
    """What the data says about one actuator's timing."""

    sample_period_s: float                 # the clock message's period: the twin's sample period
    clock_message: str
    message_period_s: dict[str, float]     # per mapped message seen
    channel_period_s: tuple[float, ...]    # per SENSORS column (nan: channel not seen)


class _Actuator:
    def __init__(self, name: str, n_msgs: int) -> None:
        self.name = name
        self.n_msgs = n_msgs
        # buffered updates per column: lists of (t, value, faulty) arrays
        self.t: list[list[np.ndarray]] = [[] for _ in range(N_CH)]
        self.v: list[list[np.ndarray]] = [[] for _ in range(N_CH)]
        self.f: list[list[np.ndarray]] = [[] for _ in range(N_CH)]
        self.msg_t: list[list[np.ndarray]] = [[] for _ in range(n_msgs)]
        self.msg_c: list[np.ndarray] = []   # counter values of the clock frames (with a counter)
        self.last_counter: int | None = None
        self.t_first = math.inf
        self.t_max = -math.inf
        self.rates: Rates | None = None
        self.clock = -1
        self.max_age = np.full(N_CH, np.nan)
        self.last_clock_t: float | None = None
        self.slot = -1
        self.emitted_to = -math.inf   # as-of time of the last sample made


def _cat(parts: list[np.ndarray], dtype=float) -> np.ndarray:
    if not parts:
        return np.empty(0, dtype)
    return parts[0] if len(parts) == 1 else np.concatenate(parts)


class MachineDecoder:
    """Frames of a machine's bus or recording -> ``SampleColumns`` per actuator (J1939 source
    address or ``node1``), with rejects; ``feed_arrays``/``finish`` for arrays (replay),
    ``feed``/``flush`` for ``can.Message``s (live). ``on_rates(actuator, Rates)`` is called once
    per actuator, before its first samples leave (the twin takes its sample period from it)."""

    def __init__(self, machine: MachineMap, on_rates: Callable[[str, Rates], None] | None = None,
                 probe_s: float = PROBE_S, reorder_s: float = REORDER_S, nodes=None) -> None:
        self.machine = machine
        self.only = set(nodes) if nodes else None  # --node: source addresses (J1939) or node 1
        self.on_rates = on_rates
        self.probe_s = probe_s
        self.reorder_s = reorder_s
        by_msg: dict[str, list] = {}
        for s in machine.signals:
            by_msg.setdefault(s.message, []).append(s)
        self.msgs = [_Message(machine.db.get_message_by_name(m), machine, sigs)
                     for m, sigs in by_msg.items()]
        self.keys = np.array([m.key for m in self.msgs], np.int64)
        # a rolling counter: its message is the clock, its steps count the samples
        self.counter = None
        if machine.counter is not None:
            ci = next(i for i, m in enumerate(self.msgs) if m.name == machine.counter[0])
            sig = self.msgs[ci].msg.get_signal_by_name(machine.counter[1])
            self.counter = (ci, _Field(sig), 1 << int(sig.length))
        # J1939 multi-packet groups (BAM, RTS/CTS) reassembled, unless the map reads the
        # transport PGNs themselves
        self.tp = (TpReassembler() if machine.j1939 and not {TP_CM, TP_DT} & set(self.keys.tolist())
                   else None)
        self.actuators: dict[int, _Actuator] = {}
        self.rejects: Counter = Counter()
        self.other_ids: Counter = Counter()
        self.frames = 0
        self._pending: list = []   # live: messages not yet decoded

    # ----------------------------------------------------------------- arrays
    def feed_arrays(self, ids, data, dlc, ts, flags=None) -> tuple[list[SampleColumns], Counter]:
        """Frames as arrays (``data`` (N, <=64) zero-padded) -> columns ready, and the rejects
        of these frames."""
        rej: Counter = Counter()
        ids = np.asarray(ids, np.int64)
        n = len(ids)
        self.frames += n
        data = np.asarray(data, np.uint8)
        if data.shape[1] < WIDTH:
            data = np.pad(data, ((0, 0), (0, WIDTH - data.shape[1])))
        dlc = np.asarray(dlc, np.int64)
        ts = np.asarray(ts, float)
        fl = np.zeros(n, np.uint8) if flags is None else np.asarray(flags, np.uint8)
        usable = np.ones(n, bool)
        for bit, reason in ((FLAG_ERROR, "error_frame"), (FLAG_REMOTE, "remote_frame")):
            hit = (fl & bit) != 0
            if hit.any():
                rej[reason] += int(hit.sum())
                usable &= ~hit
        ext = (fl & FLAG_EXTENDED) != 0
        key = np.where(ext, pgn_of(ids), -1) if self.machine.j1939 else ids
        long_msgs = None
        if self.tp is not None:  # J1939 transport frames: reassembled, not other traffic
            tp = usable & ((key == TP_CM) | (key == TP_DT))
            if tp.any():
                usable &= ~tp
                long_msgs = self._reassemble(ids[tp], data[tp], dlc[tp], ts[tp], rej)
        self._ingest(ids, data, dlc, ts, ext, key, usable, rej)
        if long_msgs is not None:
            self._ingest(*long_msgs, rej)
        self.rejects.update(rej)
        cols, more = self._emit(final=False)
        rej.update(more)
        self.rejects.update(more)
        return cols, rej

    def _reassemble(self, ids, data, dlc, ts, rej: Counter):
        """TP frames (time order) through the reassembler: the complete transfers as frame
        arrays for ``_ingest`` (as wide as the longest), or None; failures into ``rej``."""
        before = Counter(self.tp.failures)
        done = []
        for r in np.argsort(ts, kind="stable").tolist():
            m = self.tp.feed(float(ts[r]), int(ids[r]), data[r, :int(dlc[r])].tobytes())
            if m is not None:
                done.append(m)
        self._tp_failures(before, rej)
        if not done:
            return None
        w = max(WIDTH, max(len(m.data) for m in done))
        buf = np.zeros((len(done), w), np.uint8)
        for i, m in enumerate(done):
            buf[i, :len(m.data)] = np.frombuffer(m.data, np.uint8)
        n = len(done)
        ids = np.array([m.frame_id for m in done], np.int64)
        return (ids, buf, np.array([len(m.data) for m in done], np.int64),
                np.array([m.t_s for m in done]), np.ones(n, bool), pgn_of(ids), np.ones(n, bool))

    def _tp_failures(self, before: Counter, rej: Counter) -> None:
        for k, v in self.tp.failures.items():
            if v > before.get(k, 0):
                rej[f"j1939 tp {k}"] += v - before.get(k, 0)

    def _ingest(self, ids, data, dlc, ts, ext, key, usable, rej: Counter) -> None:
        """Match frames to the mapped messages (other traffic counted by id), decode them and
        buffer each actuator's readings."""
        n = len(ids)
        actor = ids & 0xFF if self.machine.j1939 else np.ones(n, np.int64)
        which = np.full(n, -1, np.int64)
        for i, m in enumerate(self.msgs):
            hit = usable & (key == m.key) & (ext == m.extended)
            which[hit] = i
        other = usable & (which < 0)
        if other.any():
            u, c = np.unique(ids[other] | (ext[other].astype(np.int64) << 40), return_counts=True)
            for k, v in zip(u.tolist(), c.tolist()):
                width = 8 if k >> 40 else 3
                self.other_ids[f"0x{k & 0x1FFFFFFF:0{width}X}"] += v
            rej["other traffic"] += int(other.sum())
        if self.only is not None:
            skip = (which >= 0) & ~np.isin(actor, list(self.only))
            if skip.any():
                rej["other_node"] += int(skip.sum())
                which[skip] = -1
        for a in np.unique(actor[which >= 0]).tolist():
            rows = np.flatnonzero((which >= 0) & (actor == a))
            st = self.actuators.get(a)
            if st is None:
                st = self.actuators[a] = _Actuator(self.machine.actuator_name(a), len(self.msgs))
            for i, m in enumerate(self.msgs):
                r = rows[which[rows] == i]
                if not len(r):
                    continue
                t = ts[r]
                st.msg_t[i].append(t)
                if self.counter is not None and i == self.counter[0]:
                    st.msg_c.append(self.counter[1].raw(data[r]).astype(np.int64))
                for col, ok, phys, bad in m.decode(data[r], dlc[r], self.machine.j1939, rej):
                    if not ok.any():
                        continue
                    st.t[col].append(t[ok])
                    st.v[col].append(m.to_si(col, phys[ok], rej))
                    st.f[col].append(bad[ok])
                st.t_first = min(st.t_first, float(t.min()))
                st.t_max = max(st.t_max, float(t.max()))

    def finish(self) -> tuple[list[SampleColumns], Counter]:
        """Everything still held (end of a recording or a live run)."""
        tp_rej: Counter = Counter()
        if self.tp is not None:
            before = Counter(self.tp.failures)
            self.tp.finish()
            self._tp_failures(before, tp_rej)
        cols, rej = self._emit(final=True)
        rej.update(tp_rej)
        self.rejects.update(rej)
        return cols, rej

    # ----------------------------------------------------------------- live messages
    def feed(self, msg) -> list[Sample]:
        """One ``can.Message``; samples come out in batches of frames (decoded as arrays)."""
        self._pending.append(msg)
        p = self._pending
        if len(p) < 32 and p[-1].timestamp - p[0].timestamp < 0.02:
            return []
        return self._samples(self._decode_pending(final=False))

    def flush(self) -> list[Sample]:
        cols = self._decode_pending(final=False) + self.finish()[0]
        return self._samples(cols)

    def _decode_pending(self, final: bool) -> list[SampleColumns]:
        if not self._pending:
            return []
        arrays = frame_arrays(self._pending)
        self._pending = []
        return self.feed_arrays(*arrays)[0]

    @staticmethod
    def _samples(cols: list[SampleColumns]) -> list[Sample]:
        return [s for c in cols for s in samples_from_columns(c)]

    # ----------------------------------------------------------------- sampling
    def _settle(self, st: _Actuator, final: bool) -> bool:
        """Rates of an actuator from its first ``probe_s`` of data (the same whatever the
        chunking: only frames inside the window count)."""
        if st.rates is not None:
            return True
        if not final and st.t_max - st.t_first < self.probe_s:
            return False
        end = st.t_first + self.probe_s

        def period(ts: np.ndarray) -> float:
            t = np.sort(ts[ts <= end])
            d = np.diff(t)
            d = d[d > 1e-4]
            return float(np.median(d)) if len(d) else math.nan

        mp = {}
        for i, m in enumerate(self.msgs):
            t = _cat(st.msg_t[i])
            if len(t):
                mp[m.name] = period(t)
        cand = [(p, i) for i, m in enumerate(self.msgs) if math.isfinite(p := mp.get(m.name, math.nan))]
        if not cand:
            return False
        p_clock, ci = min(cand)
        if self.counter is not None and math.isfinite(mp.get(self.msgs[self.counter[0]].name, math.nan)):
            ci = self.counter[0]
            p_clock = mp[self.msgs[ci].name]
        P = snap_period(p_clock)
        chp = np.full(N_CH, np.nan)
        for col in range(N_CH):
            t = _cat(st.t[col])
            if len(t):
                q = period(t)
                chp[col] = snap_period(q) if math.isfinite(q) else P
        st.clock = ci
        st.rates = Rates(P, self.msgs[ci].name, mp, tuple(chp.tolist()))
        st.max_age = 1.5 * np.fmax(chp, P) + 0.5 * P
        if self.on_rates is not None:
            self.on_rates(st.name, st.rates)
        return True

    def _time_slots(self, st: _Actuator, P: float, horizon: float, rej: Counter):
        """(clock frame times, sample numbers) of the clock frames ready: each advances
        round(dt / P) >= 1 slots from the one before (sorted by time: reordering is undone)."""
        ct = np.sort(_cat(st.msg_t[st.clock]))
        ready = ct + 0.5 * P <= horizon
        if not ready.any():
            return None
        tk = ct[ready]
        st.msg_t[st.clock] = [ct[~ready]]
        prev = st.last_clock_t
        d = np.diff(tk, prepend=tk[0] if prev is None else prev)
        steps = np.rint(d / P).astype(np.int64)
        if prev is None:
            steps[0] = 1  # the first sample is slot 0 (st.slot starts at -1)
        rep = steps <= 0
        if rep.any():
            rej["slot_repeat"] += int(rep.sum())
            tk, steps = tk[~rep], steps[~rep]
        if not len(tk):
            return None
        gaps = steps[steps > 1] - 1
        if len(gaps):
            rej["lost_samples"] += int(gaps.sum())
        slots = st.slot + np.cumsum(steps)
        st.slot, st.last_clock_t = int(slots[-1]), float(tk[-1])
        return tk, slots

    def _counter_slots(self, st: _Actuator, P: float, horizon: float, rej: Counter):
        """The same with a rolling counter: frames in arrival order, each advancing by its
        counter step (a wrap unseen in an outage sized by the time gap); a repeated counter, or
        one that steps back (a late frame), is dropped as ``slot_repeat``."""
        ct = _cat(st.msg_t[st.clock])
        cc = _cat(st.msg_c, np.int64)
        not_ready = np.flatnonzero(ct + 0.5 * P > horizon)
        k = int(not_ready[0]) if len(not_ready) else len(ct)  # a prefix: arrival order kept
        if k == 0:
            return None
        st.msg_t[st.clock], st.msg_c = [ct[k:]], [cc[k:]]
        mod = self.counter[2]
        tk_out, slots = [], []
        slot, last_c, last_t = st.slot, st.last_counter, st.last_clock_t
        for t, c in zip(ct[:k].tolist(), cc[:k].tolist()):
            if last_c is None:
                step = 1
            else:
                dc = (c - last_c) % mod
                n_time = round((t - last_t) / P)
                if dc == 0 or (dc > mod // 2 and n_time < mod // 2):
                    rej["slot_repeat"] += 1
                    continue
                step = dc + mod * max(0, round((n_time - dc) / mod))
                if step > 1:
                    rej["lost_samples"] += step - 1
            slot += step
            last_c, last_t = c, t
            tk_out.append(t)
            slots.append(slot)
        st.slot, st.last_counter, st.last_clock_t = slot, last_c, last_t
        if not tk_out:
            return None
        return np.array(tk_out), np.array(slots, np.int64)

    def _emit(self, final: bool) -> tuple[list[SampleColumns], Counter]:
        rej: Counter = Counter()
        out: list[SampleColumns] = []
        for st in self.actuators.values():
            if not self._settle(st, final):
                continue
            P = st.rates.sample_period_s
            horizon = math.inf if final else st.t_max - self.reorder_s
            got = (self._time_slots(st, P, horizon, rej) if self.counter is None
                   else self._counter_slots(st, P, horizon, rej))
            if got is None:
                continue
            tk, slots = got
            for i in range(len(self.msgs)):
                if i != st.clock:
                    t = _cat(st.msg_t[i])
                    st.msg_t[i] = [t[t > tk.max()]] if len(t) else []
            asof = tk + 0.5 * P
            clock_cols = {c.column for c in self.msgs[st.clock].channels if c.mux is None}
            vals = np.full((len(tk), N_CH), np.nan)
            fault = np.zeros((len(tk), N_CH), bool)
            for col in range(N_CH):
                t = _cat(st.t[col])
                if not len(t):
                    continue
                v, f = _cat(st.v[col]), _cat(st.f[col], bool)
                order = np.argsort(t, kind="stable")
                t, v, f = t[order], v[order], f[order]
                own = col in clock_cols  # read from the clock frame itself, not the latest
                j = np.searchsorted(t, tk if own else asof, side="right") - 1
                has = j >= 0
                jj = np.maximum(j, 0)
                fresh = has & ((t[jj] == tk) if own else (asof - t[jj] <= st.max_age[col]))
                vals[:, col] = np.where(fresh, v[jj], np.nan)
                fault[:, col] = fresh & f[jj]
                # keep the last reading at or before the last sample (it may still be held)
                keep_from = max(int(j.max()), 0)
                st.t[col], st.v[col], st.f[col] = [t[keep_from:]], [v[keep_from:]], [f[keep_from:]]
            st.emitted_to = float(asof.max())
            out.append(SampleColumns(st.name, slots.astype(np.int64), tk, vals, fault, "seq"))
        return out, rej


def frame_arrays(msgs) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(ids, data[N, 64], dlc, timestamps, flags) of ``can.Message``s (FD frames up to 64 bytes)."""
    n = len(msgs)
    ids = np.empty(n, np.int64)
    dlc = np.empty(n, np.int64)
    ts = np.empty(n)
    fl = np.zeros(n, np.uint8)
    buf = bytearray(WIDTH * n)
    for i, m in enumerate(msgs):
        ids[i] = m.arbitration_id
        d = bytes(m.data or b"")[:WIDTH]
        dlc[i] = len(d)
        buf[WIDTH * i: WIDTH * i + len(d)] = d
        ts[i] = m.timestamp
        fl[i] = ((FLAG_EXTENDED if m.is_extended_id else 0) | (FLAG_REMOTE if m.is_remote_frame else 0)
                 | (FLAG_ERROR if m.is_error_frame else 0) | (FLAG_FD if m.is_fd else 0))
    return ids, np.frombuffer(bytes(buf), np.uint8).reshape(n, WIDTH), dlc, ts, fl


# --------------------------------------------------------------------------- the twin's side

def block_samples_for(P: float, block_s: float) -> int:
    """Samples per block at sample period ``P`` for blocks ``block_s`` long (at least one)."""
    return max(1, int(round(block_s / P)))


def twin_config_for(cfg, rates: Rates, machine: MachineMap | None = None):
    """``cfg`` (a ``TwinConfig``) adapted to an actuator's rates (pure): blocks as long as the
    config's (``[blocks]`` block_samples x sample_period_s: 20 ms by default) and holding at least
    ``min_block_samples`` samples, up to ``grow_max_s`` and to no more than the estimator's
    dp/dt window over ``min_window_blocks`` (0.2 s / 4: 50 ms blocks of 5 samples at 100 Hz,
    one-sample blocks at 20 and 10 Hz), the sample period
    from the data, stuck times scaled to each channel's own period (as many readings as the
    built-in contract's: 30 of a fast channel, 6.5 of a 100 Hz one), a stale timeout of at least
    5 samples, and the machine's missing sensors marked absent.

    The estimator's windows are durations (``EstimatorConfig.dpdt_window_s``, ``gate_reset_s``)
    but span at least ``min_window_blocks`` blocks: with blocks longer than the window over that
    many, the window grows (100 ms blocks: 0.4 s instead of 0.2 s), and a hold shorter than
    ``settle_s`` plus the window gives the continuity equation no block at all. On the family of
    circuits through the example J1939 layout (``benchmarks/circuit_family.py --machine``) 100 ms
    blocks left a plant with 0.9 s holds without a leakage baseline (its seal step never
    alarmed) and C_t behind a wearing seal at 81-88 % coverage; blocks capped at the window's
    quarter see the holds as the contract's 20 ms blocks do, at 0.4 of their filter cost per
    second of data."""
    P = rates.sample_period_s
    b, e = cfg.block, cfg.estimator
    grow_s = min(b.grow_max_s, e.dpdt_window_s / max(e.min_window_blocks, 1))
    n = max(block_samples_for(P, b.block_samples * b.sample_period_s),
            min(b.min_block_samples, block_samples_for(P, grow_s)))
    builtin = (1e-3,) * 6 + (1e-2,) * 3  # the contract's period of each channel
    stuck = tuple(s if not s else s * max(1.0, (cp if math.isfinite(cp) else P) / bp)
                  for s, cp, bp in zip(b.stuck_s, rates.channel_period_s, builtin))
    block = replace(b, block_samples=n, sample_period_s=P, stuck_s=stuck)
    env = cfg.envelope
    if machine is not None:
        absent = tuple(dict.fromkeys(tuple(env.absent_sensors) + machine.absent))
        env = replace(env, absent_sensors=absent)
    return replace(cfg, block=block, envelope=env, stale_s=max(cfg.stale_s, 5 * P),
                   seq_modulus=0)


def attach(twin, machine: MachineMap | None = None) -> Callable[[str, Rates], None]:
    """An ``on_rates`` callback that creates the actuator in ``twin`` with its own rates'
    config (``twin_config_for``) before its first samples arrive."""
    def on_rates(name: str, rates: Rates) -> None:
        if name in twin.actuators:
            return
        base = twin.config
        twin.config = twin_config_for(base, rates, machine)
        try:
            twin.actuator(name)
        finally:
            twin.config = base
    return on_rates


def decoder_from_config(path, twin=None, nodes=None):
    """The CAN decoder a config file asks for: a ``MachineDecoder`` for a ``[can]`` section
    (rates wired into ``twin`` if given), else the built-in contract's ``CanDecoder``."""
    from hydrotwin.adapters.can.machine import load_machine

    machine = load_machine(path)
    if machine is None:
        from hydrotwin.adapters.runtime.decode import CanDecoder
        return CanDecoder(nodes)
    return MachineDecoder(machine, attach(twin, machine) if twin is not None else None, nodes=nodes)
