"""The virtual test bench: the plant, what its sensors would see, and how that goes on a wire.

Library use (the ``demo`` and the benchmarks call it in-process)::

    bench = Bench(params, scenario, seed=1)             # faults from the scenario's [[sensor_fault]]
    for chunk in bench.chunks(60.0):                    # Chunk: t_s, seq, values, faulty, ...
        ...
    enc = CanEncoder(node=1, start_time=t0)             # or ZenohEncoder(key, batch=10)
    items, rows = enc.encode(chunk)                     # can.Messages / (rt, key, payload)
    stats = run_bench(bench, enc, [bus.send], speed=1.0)   # paced; speed=None: as fast as possible

Timing: sample ``seq`` (from 0) is the plant at ``t_s = seq * 1 ms``. HYD_PRESSURE and HYD_MOTION
carry every sample; HYD_DRIVE (t_oil, n_shaft, tq_shaft) is read every 10th sample (seq % 10 == 0,
100 Hz) with its own counter ``seq // 10`` and is sent just before that sample's pressure frame.
In ``Chunk.values`` the drive columns hold the last 100 Hz reading (as a receiver that keeps the
latest HYD_DRIVE sees them); the Zenoh JSON does the same: each 1 ms object repeats the last drive
reading, null once no reading came for 50 ms (lost drive frames; like the CAN assembler's
``drive_max_age_s``). Every frame, message and record is stamped ``start_time + t_s`` (the
sensor's clock, whatever the pacing), so ``--fast`` recordings replay with the true timing.

Resolutions come from the DBC (``can_layout``): the sensor model quantises to them.
Frame faults (``hydrotwin.twin.plant.sensor_faults.FrameFault``) are decided per frame in ``Bench.chunks`` with
their own seeded generators (``Chunk.lost``, ``Chunk.bad_length``); CAN: a lost frame is not sent,
a wrong-length one is sent with its first 6 bytes (DLC 6). Zenoh: a sample whose pressure or
motion frame is lost is not sent; a message holding a wrong-length sample is sent cut in half
(malformed JSON, the receiver rejects it with all its samples).
"""

from __future__ import annotations

import math
import queue
import sys
import threading
import time
from array import array
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import can
import numpy as np

from hydrotwin.twin.params import Params
from hydrotwin.twin.plant.simulator import DT_S, TRUTH_FIELDS, Plant
from hydrotwin.twin.sample import SENSORS, fault_words
from hydrotwin.twin.plant.scenario import Scenario
from hydrotwin.twin.plant.sensor_faults import MESSAGES, FrameFault, faults_of
from hydrotwin.twin.plant.sensors import SLOW, SensorFault, SensorModel, SensorSpec, default_specs

from hydrotwin.adapters.can.codec import PACKERS, _check_node
from hydrotwin.adapters.runtime.pipeline import Pacer
from hydrotwin.adapters.can.layout import DRIVE, LAYOUT, MOTION, PRESSURE, SENSOR_SIGNALS
from hydrotwin.adapters.zenoh.telemetry import BATCH_ENCODERS, T_RESOLUTION_S, check_layout, sample_texts

DRIVE_EVERY = 10  # HYD_DRIVE every 10th sample: 100 Hz
DRIVE_MAX_AGE_S = 0.05  # Zenoh: drive fields null after this long without a reading
WRONG_DLC = 6
_MSG_INDEX = {m: i for i, m in enumerate(MESSAGES)}  # pressure 0, motion 1, drive 2
_SLOW_COLS = [SENSORS.index(n) for n in SLOW]


def dbc_resolutions() -> dict[str, float]:
    """SI resolution of each sensor channel, from the DBC signal scales."""
    out: dict[str, float] = {}
    for msg, sigs in SENSOR_SIGNALS.items():
        for sig, (field_name, _bit) in sigs.items():
            s = LAYOUT[msg].sig(sig)
            out[field_name] = s.scale * s.si
    return out


class Chunk(NamedTuple):
    """A run of consecutive 1 ms samples. ``values`` / ``faulty`` are (n, len(SENSORS)) in
    ``SENSORS`` order (SI; NaN where the node flags the sensor, drive columns held from the last
    100 Hz reading); ``drive`` marks rows where a drive reading was taken; ``lost`` and
    ``bad_length`` are (n, 3) per message (pressure, motion, drive) for frame faults;
    ``truth`` the plant's truth arrays (``hydrotwin.twin.plant.simulator.outputs`` keys) at the same instants."""

    t_s: np.ndarray
    seq: np.ndarray
    values: np.ndarray
    faulty: np.ndarray
    drive: np.ndarray
    lost: np.ndarray
    bad_length: np.ndarray
    truth: dict[str, np.ndarray]


def _truth_arrays(tr) -> dict[str, np.ndarray]:
    return {f: np.array([getattr(tr, f)]) for f in TRUTH_FIELDS if f != "phase"}


class _FrameFaultPlan:
    """Which frames each FrameFault hits (seeded; independent of chunking)."""

    def __init__(self, faults: Sequence[FrameFault], seed: int) -> None:
        self.faults = tuple(faults)
        self._rng = [np.random.default_rng([seed, 7919, i]) for i in range(len(self.faults))]
        # count faults: the frame counters hit (pressure/motion: sample seq; drive: drive seq)
        self._hits: list[set[int]] = []
        for f in self.faults:
            period = DT_S * (DRIVE_EVERY if f.message == "drive" else 1)
            hits: set[int] = set()
            if f.count:
                for j in range(f.count):
                    hits.add(int(math.floor((f.start_s + (j + 0.5) * f.duration_s / f.count) / period + 0.5)))
            self._hits.append(hits)

    def masks(self, t: np.ndarray, seq: np.ndarray, drive: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n = len(t)
        lost = np.zeros((n, 3), dtype=bool)
        bad = np.zeros((n, 3), dtype=bool)
        for f, rng, hits in zip(self.faults, self._rng, self._hits):
            col = _MSG_INDEX[f.message]
            rows = drive if f.message == "drive" else np.ones(n, dtype=bool)
            on = rows & (t >= f.start_s - 1e-9) & (t < f.end_s - 1e-9)
            if f.count:
                ctr = seq // DRIVE_EVERY if f.message == "drive" else seq
                hit = on & np.isin(ctr, np.fromiter(hits, dtype=np.int64, count=len(hits)))
            else:
                u = rng.random(n)  # drawn for every row so chunking does not change the draws
                period = DT_S * (DRIVE_EVERY if f.message == "drive" else 1)
                p = f.fraction if f.fraction else f.rate_hz * period
                hit = on & (u < p)
            (lost if f.kind == "lost_frames" else bad)[:, col] |= hit
        bad &= ~lost
        return lost, bad


class Bench:
    """The plant under a scenario, seen through its sensors, in chunks of 1 ms samples."""

    def __init__(self, params: Params | None = None, scenario: Scenario | None = None,
                 seed: int = 0, specs: dict[str, SensorSpec] | None = None, *,
                 sensor_faults: Sequence[SensorFault] | None = None,
                 frame_faults: Sequence[FrameFault] | None = None,
                 resolution: dict[str, float] | None = None) -> None:
        if scenario is None:
            from hydrotwin.adapters.rig.scenario_files import load_builtin

            scenario = load_builtin("nominal")
        self.plant = Plant(params, scenario)
        self.scenario = self.plant.scenario
        self.seed = int(seed)
        vf, ff = faults_of(self.scenario)
        self.sensor_faults = tuple(vf if sensor_faults is None else sensor_faults)
        self.frame_faults = tuple(ff if frame_faults is None else frame_faults)
        self.specs = dict(specs or default_specs())
        self.resolution = dbc_resolutions() if resolution is None else dict(resolution)
        # fast channels at 1 kHz, drive channels at 100 Hz (own generators: independent noise)
        self._fast = SensorModel(self.specs, self.sensor_faults, self.resolution, self.seed)
        self._slow = SensorModel(self.specs, self.sensor_faults, self.resolution,
                                 self.seed + 0x5EED5)
        self._plan = _FrameFaultPlan(self.frame_faults, self.seed)
        self._next_seq = 0
        self._held = np.full(len(SLOW), np.nan)
        self._held_bad = np.zeros(len(SLOW), dtype=bool)

    @property
    def next_seq(self) -> int:
        return self._next_seq

    def _truth(self, n: int) -> dict[str, np.ndarray]:
        """Truth of the next ``n`` samples (sample k is the plant at k * dt)."""
        if self._next_seq == 0:
            first = _truth_arrays(self.plant.truth())
            if n == 1:
                return first
            rest = self.plant.run((n - 1) * DT_S)
            return {k: np.concatenate((first[k], rest[k])) for k in first}
        return self.plant.run(n * DT_S)

    def next_chunk(self, n: int) -> Chunk:
        """The next ``n`` samples."""
        s0 = self._next_seq
        truth = self._truth(n)
        seq = np.arange(s0, s0 + n, dtype=np.int64)
        t = seq * DT_S
        truth["t_s"] = t  # exact grid times (the plant's own t_s agree to rounding)
        vals, bad = self._fast.measure(truth)
        values = np.column_stack([vals[k] for k in SENSORS])
        faulty = np.column_stack([bad[k] for k in SENSORS])
        drive = seq % DRIVE_EVERY == 0
        idx = np.flatnonzero(drive)
        if len(idx):
            sv, sb = self._slow.measure({k: v[idx] for k, v in truth.items()})
            dv = np.column_stack([sv[k] for k in SLOW])
            db = np.column_stack([sb[k] for k in SLOW])
        else:
            dv = np.empty((0, len(SLOW)))
            db = np.empty((0, len(SLOW)), dtype=bool)
        # hold each drive reading until the next (carry across chunks)
        pos = np.cumsum(drive) - 1  # index into idx of the latest reading at or before each row
        dv_ext = np.vstack([self._held[None, :], dv])
        db_ext = np.vstack([self._held_bad[None, :], db])
        values[:, _SLOW_COLS] = dv_ext[pos + 1]
        faulty[:, _SLOW_COLS] = db_ext[pos + 1]
        if len(idx):
            self._held, self._held_bad = dv[-1].copy(), db[-1].copy()
        lost, bad_len = self._plan.masks(t, seq, drive)
        self._next_seq = s0 + n
        return Chunk(t, seq, values, faulty, drive, lost, bad_len, truth)

    def chunks(self, duration_s: float | None = None, chunk_s: float = 0.05) -> Iterator[Chunk]:
        """Chunks of ``chunk_s`` (rounded to whole 10 ms) until ``duration_s`` more simulated
        seconds (default: the scenario's duration) have been sampled."""
        dur = self.scenario.duration_s if duration_s is None else duration_s
        total = int(round(dur / DT_S))
        step = max(DRIVE_EVERY * 2, int(round(chunk_s / DT_S / DRIVE_EVERY)) * DRIVE_EVERY)
        done = 0
        while done < total:
            n = min(step, total - done)
            if 0 < total - done - n < DRIVE_EVERY * 2:
                n = total - done  # no tiny last chunk (the sensor model wants >= 2 drive rows)
            yield self.next_chunk(n)
            done += n


# --------------------------------------------------------------------------- CAN frames

class CanEncoder:
    """Chunks -> ``can.Message``s of node ``node`` (drive, pressure, motion per sample)."""

    def __init__(self, node: int = 1, start_time: float = 0.0) -> None:
        _check_node(node)
        self.node = node
        self.start_time = float(start_time)
        self._p, self._m, self._d = PACKERS[PRESSURE], PACKERS[MOTION], PACKERS[DRIVE]
        self._ids = (LAYOUT[PRESSURE].frame_id(node), LAYOUT[MOTION].frame_id(node),
                     LAYOUT[DRIVE].frame_id(node))
        self.frames = 0
        self.lost = 0
        self.wrong_length = 0

    def encode(self, chunk: Chunk) -> tuple[list[can.Message], list[int]]:
        """The frames of ``chunk`` in send order and the chunk row each belongs to."""
        n = len(chunk.seq)
        pb = self._p.pack_rows(chunk.values, chunk.faulty, chunk.seq)
        mb = self._m.pack_rows(chunk.values, chunk.faulty, chunk.seq)
        di = np.flatnonzero(chunk.drive)
        db = self._d.pack_rows(chunk.values[di], chunk.faulty[di], chunk.seq[di] // DRIVE_EVERY)
        dpos = {int(r): j for j, r in enumerate(di)}
        ts = (self.start_time + chunk.t_s).tolist()
        lost = chunk.lost.tolist()
        bad = chunk.bad_length.tolist()
        idp, idm, idd = self._ids
        Msg = can.Message
        msgs: list[can.Message] = []
        rows: list[int] = []
        nlost = nbad = 0
        for i in range(n):
            lo, ba, t = lost[i], bad[i], ts[i]
            # send order within a sample: drive (when due), pressure, motion; k: lost/bad column
            for k, fid, buf, j in ((2, idd, db, dpos.get(i)), (0, idp, pb, i), (1, idm, mb, i)):
                if j is None:
                    continue
                if lo[k]:
                    nlost += 1
                    continue
                msgs.append(Msg(timestamp=t, arbitration_id=fid, is_extended_id=False,
                                data=buf[8 * j: 8 * j + (WRONG_DLC if ba[k] else 8)]))
                nbad += ba[k]
                rows.append(i)
        self.frames += len(msgs)
        self.lost += nlost
        self.wrong_length += nbad
        return msgs, rows

    def finish(self) -> tuple[list, list[int]]:
        return [], []


# --------------------------------------------------------------------------- Zenoh messages

_T_DEC = max(0, -math.floor(math.log10(T_RESOLUTION_S) + 1e-9))


class ZenohEncoder:
    """Chunks -> telemetry messages ``(rt, key, payload)`` of ``batch`` samples each
    (batch 1: one JSON object per sample; else a JSON array of objects, or with ``layout``
    "columns" one object of arrays; a batch may span chunks). ``layout`` "binary": binary
    batches (``binary_batch``) of ``batch`` samples, of one sample too."""

    def __init__(self, key: str, batch: int = 1, start_time: float = 0.0,
                 layout: str = "rows") -> None:
        if batch < 1:
            raise ValueError("batch must be >= 1")
        self.key = key
        self.batch = int(batch)
        self.layout = check_layout(layout)
        # pending rows as (seq, t, values, fault) tuples for the layouts made from columns
        self.columns = layout == "binary" or (layout == "columns" and self.batch > 1)
        self.start_time = float(start_time)
        self.frames = 0  # messages made
        self.lost = 0  # samples (or drive readings) dropped by lost_frames
        self.wrong_length = 0  # malformed messages
        self._pending: list = []  # texts, or (seq, t, values, fault) rows of a column batch
        self._pending_bad = False
        self._pending_rt = 0.0
        self._drive = (np.full(len(SLOW), np.nan), np.zeros(len(SLOW), dtype=bool), -math.inf)

    def _drive_columns(self, chunk: Chunk) -> tuple[np.ndarray, np.ndarray]:
        """Drive values/flags per row as received: last non-lost reading, null when too old."""
        n = len(chunk.seq)
        got = chunk.drive & ~chunk.lost[:, 2]
        self.lost += int((chunk.drive & chunk.lost[:, 2]).sum())
        idx = np.flatnonzero(got)
        hv, hb, ht = self._drive
        dv = np.vstack([hv[None, :], chunk.values[idx][:, _SLOW_COLS]])
        db = np.vstack([hb[None, :], chunk.faulty[idx][:, _SLOW_COLS]])
        dt = np.concatenate(([ht], chunk.t_s[idx]))
        pos = np.cumsum(got)
        vals, bad, age = dv[pos], db[pos], chunk.t_s - dt[pos]
        stale = age > DRIVE_MAX_AGE_S + 1e-9
        vals = np.where(stale[:, None], np.nan, vals)
        bad = bad & ~stale[:, None]
        if len(idx):
            self._drive = (dv[-1].copy(), db[-1].copy(), float(dt[-1]))
        assert vals.shape == (n, len(SLOW))
        return vals, bad

    def _emit(self, out: list, rows: list[int], row: int) -> None:
        if self.columns:
            seq, t, values, fault = zip(*self._pending)
            payload = BATCH_ENCODERS[self.layout](seq, t, np.array(values), fault)
        else:
            body = self._pending[0] if self.batch == 1 else "[" + ",".join(self._pending) + "]"
            payload = body.encode("ascii")
        if self._pending_bad:
            payload = payload[: len(payload) // 2]
            self.wrong_length += 1
        out.append((self._pending_rt, self.key, payload))
        rows.append(row)
        self.frames += 1
        self._pending = []
        self._pending_bad = False

    def encode(self, chunk: Chunk) -> tuple[list[tuple[float, str, bytes]], list[int]]:
        values = chunk.values.copy()
        faulty = chunk.faulty.copy()
        dv, dbad = self._drive_columns(chunk)
        values[:, _SLOW_COLS] = dv
        faulty[:, _SLOW_COLS] = dbad
        gone = chunk.lost[:, 0] | chunk.lost[:, 1]
        self.lost += int(gone.sum())
        bad_rows = chunk.bad_length.any(axis=1).tolist()
        values[faulty] = np.nan
        rt = np.round(self.start_time + chunk.t_s, _T_DEC)
        ts = rt.tolist()
        fault = fault_words(faulty)
        if self.columns:
            texts = list(zip(chunk.seq.tolist(), ts, values, fault.tolist()))
        else:
            texts = sample_texts(chunk.seq, rt, values, fault)
        gone_l = gone.tolist()
        out: list = []
        rows: list[int] = []
        pend = self._pending
        for i in range(len(texts)):
            if gone_l[i]:
                continue
            pend.append(texts[i])
            self._pending_bad |= bad_rows[i]
            self._pending_rt = ts[i]
            if len(pend) >= self.batch:
                self._emit(out, rows, i)
                pend = self._pending
        return out, rows

    def finish(self) -> tuple[list, list[int]]:
        """A last, partial batch."""
        out: list = []
        rows: list[int] = []
        if self._pending:
            self._emit(out, rows, -1)
        return out, rows


# --------------------------------------------------------------------------- runner


@dataclass
class BenchStats:
    samples: int = 0
    frames: int = 0  # CAN frames or Zenoh messages sent (faulty ones included)
    dropped: int = 0  # frames (CAN) / samples and drive readings (Zenoh) dropped by lost_frames
    wrong_length: int = 0
    sim_s: float = 0.0
    wall_s: float = 0.0
    paced: bool = False
    lateness_s: np.ndarray = field(default_factory=lambda: np.empty(0))

    def lateness_p99_s(self) -> float:
        return float(np.percentile(self.lateness_s, 99)) if len(self.lateness_s) else math.nan

    def line(self, unit: str = "frames") -> str:
        s = (f"{self.samples} samples, {self.frames} {unit}, {self.dropped} dropped by fault, "
             f"{self.wrong_length} wrong length")
        if self.paced:
            s += (f", lateness p99 {self.lateness_p99_s() * 1e3:.3f} ms "
                  f"(max {float(self.lateness_s.max(initial=0.0)) * 1e3:.1f} ms)")
        else:
            s += ", lateness p99 n/a (not real time)"
        rate = self.sim_s / self.wall_s if self.wall_s > 0 else math.inf
        return s + f"; {self.sim_s:.3f} s simulated in {self.wall_s:.2f} s ({rate:.1f}x)"


_DONE = object()


def _prefetch(gen: Iterator, depth: int, stop: threading.Event) -> Iterator:
    """Run ``gen`` in a thread, ``depth`` items ahead (exceptions re-raised here)."""
    q: queue.Queue = queue.Queue(maxsize=depth)

    def work() -> None:
        try:
            for item in gen:
                while not stop.is_set():
                    try:
                        q.put(item, timeout=0.05)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    break
        except BaseException as exc:  # noqa: BLE001 - handed to the consumer
            item = exc
        else:
            item = _DONE
        while True:
            try:
                q.put(item, timeout=0.05)
                return
            except queue.Full:
                if stop.is_set():
                    return

    th = threading.Thread(target=work, name="bench-plant", daemon=True)
    th.start()
    try:
        while True:
            try:
                item = q.get(timeout=0.05)
            except queue.Empty:
                if stop.is_set():
                    return
                continue
            if item is _DONE:
                return
            if isinstance(item, BaseException):
                raise item
            yield item
    finally:
        stop.set()
        th.join(timeout=1.0)


def run_bench(bench: Bench, encoder, sinks: Sequence[Callable], *,
              duration_s: float | None = None, speed: float | None = 1.0,
              stop: threading.Event | None = None, truth=None,
              chunk_s: float | None = None, sleep=time.sleep) -> BenchStats:
    """Drive ``bench`` for ``duration_s`` and hand each encoded item (a ``can.Message`` or an
    ``(rt, key, payload)``) to every sink in ``sinks``, in order. ``speed`` times real time, each
    sample paced to its due time (lateness measured); ``None``: as fast as possible. ``truth``: a
    ``TruthWriter`` fed every chunk. Stops early when ``stop`` is set."""
    stop = stop or threading.Event()
    paced = speed is not None
    if paced and not speed > 0:
        raise ValueError("speed must be > 0")
    if chunk_s is None:
        chunk_s = 0.02 if paced else 1.0  # paced: small chunks, the plant thread holds the GIL less
    stats = BenchStats(paced=paced)
    late = array("d")
    sent = 0

    def produce():
        for chunk in bench.chunks(duration_s, chunk_s):
            items, rows = encoder.encode(chunk)
            text = truth.format(chunk) if truth is not None else None
            yield chunk, items, rows, text

    old_switch = sys.getswitchinterval()
    inner_stop = threading.Event()
    t_wall0 = time.perf_counter()
    started = False
    pacer = Pacer(speed, clock=time.perf_counter, sleep=sleep)
    try:
        if paced:
            sys.setswitchinterval(1e-4)  # the plant thread must not hold the GIL for 5 ms
            source = _prefetch(produce(), 3, inner_stop)
        else:
            source = produce()
        for chunk, items, rows, text in source:
            if not started:  # wall time from the first chunk (the plant may take a while to start)
                started = True
                t_wall0 = time.perf_counter()
            if paced:
                tt = chunk.t_s
                last_row = -1
                for item, r in zip(items, rows):
                    if r != last_row:
                        if stop.is_set():
                            break
                        pacer.wait(float(tt[r]))
                        late.append(pacer.late_s)
                        last_row = r
                    for s in sinks:
                        s(item)
                    sent += 1
                if stop.is_set():
                    n_sent = int(np.searchsorted(chunk.t_s, tt[last_row], side="right")) if last_row >= 0 else 0
                    stats.samples += n_sent
                    stats.sim_s += n_sent * DT_S
                    break
            else:
                for item in items:
                    for s in sinks:
                        s(item)
                sent += len(items)
            if text is not None:
                truth.write_text(text)
            stats.samples += len(chunk.seq)
            stats.sim_s += len(chunk.seq) * DT_S
            if stop.is_set():
                break
        if not stop.is_set():
            items, _ = encoder.finish()
            for item in items:
                for s in sinks:
                    s(item)
            sent += len(items)
    finally:
        inner_stop.set()
        sys.setswitchinterval(old_switch)
    stats.wall_s = time.perf_counter() - t_wall0
    stats.frames = sent
    stats.dropped = encoder.lost
    stats.wrong_length = encoder.wrong_length
    stats.lateness_s = np.frombuffer(late, dtype=float).copy() if len(late) else np.empty(0)
    return stats


__all__ = ["Bench", "Chunk", "CanEncoder", "ZenohEncoder", "BenchStats", "run_bench",
           "dbc_resolutions", "DRIVE_EVERY"]
