"""The twin pipeline for many actuators: samples in, blocks, estimates and events out.

Pure computation: sources and sinks live in ``adapters``. Data flows one way:
samples (decoded by an adapter) -> ``BlockBuilder`` -> ``Estimator`` -> ``Baseline`` and
``EnvelopeMonitor`` -> ``Output`` for the sinks. Feeding the same samples, in any chunking,
gives the same outputs: live runs and replays agree.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field, replace

import numpy as np

from hydrotwin.twin.blocks import N_CH, Block, BlockBuilder, BlockConfig, silent_block, whole_blocks
from hydrotwin.twin.finite import json_number
from hydrotwin.twin.envelope import EnvelopeConfig, EnvelopeMonitor, Event
from hydrotwin.twin.estimator import IA, Baseline, Estimate, Estimator, EstimatorConfig
from hydrotwin.twin.params import Params
from hydrotwin.twin.sample import Sample
from hydrotwin.twin.verdicts import CycleVerdicts, VerdictConfig
from hydrotwin.twin.derived import Derived, derive_at


@dataclass(frozen=True)
class TwinConfig:
    """Everything that tunes the twin; the defaults suit a 1 kHz bench of the DBC contract."""

    block: BlockConfig = field(default_factory=BlockConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    envelope: EnvelopeConfig = field(default_factory=EnvelopeConfig)
    baseline_learn_s: float = 30.0
    baseline_leak_40c: float | None = None  # from a baseline file: skips learning
    stale_s: float = 0.5
    # while an input is silent, one stale output per this much twin time (TWIN_STATE and the
    # Zenoh state keep their 10 Hz), on the grid of its multiples
    state_period_s: float = 0.1
    seq_modulus: int = 256
    # "seq": sample time from the sequence counter (t0 + n * sample period), immune to bus and
    # playback timing jitter, so a live run and a replay agree; "sender": the samples' own time.
    clock: str = "seq"
    # per-cycle efficiency verdicts of a machine repeating a load cycle (off unless cycle_s > 0)
    verdicts: VerdictConfig = field(default_factory=VerdictConfig)
    # the EKF's covariance algebra (twin.ekf_kernels): "numpy", "numba" (compiled, the ``fast``
    # extra) or "auto" (numba where installed)
    kernels: str = "auto"


class Output:
    """What one block produced for one actuator. A block that received nothing
    (``block.received == 0``) is a tick of a silent input: the last estimate held, the flags
    with ``stale`` set (``ActuatorTwin.tick``).

    ``derived`` (expected readings and loss split, ``twin/derived.py``) is computed when first
    asked for, from what the twin had after this block (``derive_from``: params and the
    filter's acceleration), and kept: only the dashboard asks, and for one block in five, so
    the other blocks do not pay for it. The value is the one ``derive`` gives at the block.
    """

    __slots__ = ("actuator", "block", "estimate", "events", "flags", "baseline_leak_40c",
                 "expected_eta_o", "_derived", "_derive_from")

    def __init__(self, actuator: str, block: Block, estimate: Estimate | None, events: list[Event],
                 flags: int, baseline_leak_40c: float, expected_eta_o: float,
                 derived: Derived | None = None,
                 derive_from: tuple[Params, float] | None = None) -> None:
        self.actuator = actuator
        self.block = block
        self.estimate = estimate
        self.events = events
        self.flags = flags
        self.baseline_leak_40c = baseline_leak_40c
        self.expected_eta_o = expected_eta_o
        self._derived = derived
        self._derive_from = derive_from if derived is None and estimate is not None else None

    @property
    def derived(self) -> Derived | None:
        src = self._derive_from
        if src is not None:
            self._derived = derive_at(self.block, self.estimate, src[0], src[1])
            self._derive_from = None
        return self._derived

    @derived.setter
    def derived(self, value: Derived | None) -> None:
        self._derived, self._derive_from = value, None

    def __repr__(self) -> str:
        return (f"Output({self.actuator!r}, t_s={self.block.t_s!r}, flags={self.flags}, "
                f"events={len(self.events)}, estimate={'yes' if self.estimate else 'none'})")


def seq_clock_times(t0, u0, u: np.ndarray, period_s: float) -> np.ndarray:
    """Twin times on the sequence clock: ``t0`` at unwrapped number ``u0``, then one sample
    period a number (scalars, or columns against rows of ``u``: the same operations)."""
    return t0 + (u - u0) * period_s


class SeqUnwrapper:
    """Wrapping sequence numbers to a monotonic sample count.

    A step of 1..``max_skip`` is taken as it comes (lost samples leave a gap). A repeat is
    rejected (``seq_repeat``). Any other step is a jump: a sender restart or an outage, or one
    corrupt counter. It is believed only when the next sample follows it (the jump's first
    sample is given up, counted ``seq_jump``), so one bad counter cannot throw away the samples
    after it. A believed jump is sized by the raw time gap (``period_s``): an 8-bit counter
    cannot tell 300 lost samples from 44.
    """

    def __init__(self, modulus: int, period_s: float = 1e-3, max_skip: int = 32) -> None:
        self.modulus = modulus
        self.period_s = period_s
        self.max_skip = max_skip
        self.last: int | None = None
        self.last_t = math.nan
        self.value = 0
        self._candidate: tuple[int, float] | None = None

    def _delta(self, a: int, b: int) -> int:
        return (b - a) % self.modulus if self.modulus else b - a

    def push(self, seq: int, t_raw: float = math.nan) -> int | str:
        """The unwrapped number, or the reject reason ("seq_repeat", "seq_jump")."""
        if self.last is None:
            self.last, self.last_t, self.value = seq, t_raw, seq
            return self.value
        delta = self._delta(self.last, seq)
        if 1 <= delta <= self.max_skip:
            self._candidate = None
            self.last, self.last_t = seq, t_raw
            self.value += delta
            return self.value
        if delta == 0:
            return "seq_repeat"
        cand = self._candidate
        if cand is not None and self._delta(cand[0], seq) == 1:
            # confirmed: the stream really continues from the jump
            gap = delta
            if self.modulus and math.isfinite(t_raw) and math.isfinite(self.last_t):
                n = round((t_raw - self.last_t) / self.period_s)
                gap = delta + self.modulus * max(0, round((n - delta) / self.modulus))
            self._candidate = None
            self.last, self.last_t = seq, t_raw
            self.value += max(gap, 1)
            return self.value
        self._candidate = (seq, t_raw)
        return "seq_jump"

    def _advance(self, last: int, value: int, last_t: float) -> None:
        """A run of samples taken, every step 1..max_skip: the last raw number, its unwrapped
        one and its time (``push_many``'s common case, and ``_take_many``'s)."""
        self._candidate = None
        self.last, self.value, self.last_t = last, value, last_t

    def push_many(self, seq: np.ndarray, t_raw: np.ndarray | None = None,
                  rejects: Counter | None = None) -> np.ndarray:
        """``push`` over arrays: unwrapped numbers, -1 where a sample is rejected."""
        seq = np.asarray(seq, dtype=np.int64)
        n = len(seq)
        if n and self.last is not None:
            # the common case, every step 1..max_skip: the numbers from the first step and a
            # cumsum of the rest (a live message's steps are all 1: no cumsum); the loop below
            # only for a chunk holding a repeat or a jump (same results: the steps are taken as
            # they come)
            d0 = int(seq[0]) - self.last
            step = seq[1:] - seq[:-1]
            if self.modulus:
                d0 %= self.modulus
                step %= self.modulus
            out = None
            if 1 <= d0 <= self.max_skip:
                first = self.value + d0
                if not np.count_nonzero(step - 1):
                    out = np.arange(first, first + n, dtype=np.int64)
                elif step.min() >= 1 and step.max() <= self.max_skip:
                    out = first + np.concatenate(([0], np.cumsum(step)))
            if out is not None:
                self._advance(int(seq[-1]), int(out[-1]),
                              float(t_raw[-1]) if t_raw is not None else math.nan)
                return out
        out = np.empty(n, dtype=np.int64)
        ts = t_raw.tolist() if t_raw is not None else [math.nan] * len(seq)
        for i, (s, t) in enumerate(zip(seq.tolist(), ts)):
            u = self.push(int(s), t)
            if isinstance(u, str):
                out[i] = -1
                if rejects is not None:
                    rejects[u] += 1
            else:
                out[i] = u
        return out


class ActuatorTwin:
    """One actuator: block builder, filter, baseline, monitor."""

    def __init__(self, name: str, params: Params, config: TwinConfig) -> None:
        self.name = name
        self.params = params
        self.config = config
        self.blocks = BlockBuilder(config.block, config.kernels)
        self.estimator = Estimator(params, config.estimator, config.block.sample_period_s,
                                   config.block.block_samples, config.kernels)
        fixed = config.baseline_leak_40c is not None
        self.baseline = Baseline(leak_coeff_40c=config.baseline_leak_40c if fixed else math.nan,
                                 learn_s=config.baseline_learn_s, fixed=fixed)
        self.monitor = EnvelopeMonitor(name, params.efficiency, params.fluid, config.envelope)
        self.seq = SeqUnwrapper(config.seq_modulus, config.block.sample_period_s)
        self.rejects: Counter[str] = Counter()
        self.samples = 0
        self.last_t = math.nan
        self.last_estimate: Estimate | None = None
        self.blocks_done = 0
        self._t0: float | None = None
        self._u0 = 0
        self._raw_last: tuple[float, float] | None = None
        self._pending_events: list[Event] = []
        self.verdicts = (CycleVerdicts(name, params.efficiency, params.fluid, config.envelope.eff_tol,
                                       config.verdicts) if config.verdicts.cycle_s > 0 else None)
        self._last_block = None
        self._rx_samples = 0  # samples counted at the last tick, and the caller's clock then
        self._rx_s = math.nan
        self._tick_t = -math.inf  # twin time of the last stale output
        self._stale_samples = 0  # samples counted when the silence raised stale

    def feed_arrays(self, seq: np.ndarray, t_s: np.ndarray, values: np.ndarray,
                    faulty: np.ndarray | None = None, clock: str | None = None) -> list[Output]:
        """Consecutive samples: raw ``seq`` (wrapping), sender time, (n, channels) values.
        ``clock`` overrides the configured time base for this source ("seq" or "sender")."""
        taken = self._take(seq, t_s, values, faulty, clock)
        return [] if taken is None else self._run(self.blocks.feed(*taken))

    def _take(self, seq, t_s, values, faulty, clock) -> tuple | None:
        """``feed_arrays`` up to the blocks: the samples' unwrapped numbers, twin times, values
        and fault bits (None if every sample was rejected), the silences' events pending."""
        t_all = np.asarray(t_s, dtype=float)
        u = self.seq.push_many(np.asarray(seq), t_all, self.rejects)
        dropped = np.count_nonzero(u < 0)  # one C call: the common chunk drops none
        if dropped == len(u):
            return None
        values = np.asarray(values, dtype=float).reshape(-1, N_CH)
        if faulty is not None:
            faulty = np.asarray(faulty, dtype=bool).reshape(-1, N_CH)
        if dropped:  # a repeat or a jump: drop those samples
            keep = u >= 0
            u, t_all, values = u[keep], t_all[keep], values[keep]
            if faulty is not None:
                faulty = faulty[keep]
        t_raw = t_s = t_all
        if (clock or self.config.clock) == "seq":
            if self._t0 is None:
                # on the microsecond grid recordings store times on (candump writes 6 decimals),
                # so a live run and the replay of its recording share one time base exactly
                self._t0, self._u0 = round(float(t_raw[0]), 6), int(u[0])
            t_s = seq_clock_times(self._t0, self._u0, u, self.config.block.sample_period_s)
        self._gap_events(t_raw, t_s)
        self.samples += len(u)
        self.last_t = float(t_s[-1])
        return u, t_s, values, faulty

    def _gap_events(self, t_raw: np.ndarray, t_twin: np.ndarray) -> None:
        """Silences longer than ``stale_s`` inside the data (a replayed outage) become a stale
        raise at its start plus ``stale_s`` and a clear when samples resume."""
        stale_s = self.config.stale_s
        gaps = []  # (twin time the silence began, its length): before the chunk, then in it
        if self._raw_last is not None and float(t_raw[0]) - self._raw_last[0] > stale_s:
            gaps.append((self._raw_last[1], float(t_raw[0]) - self._raw_last[0]))
        self._raw_last = (float(t_raw[-1]), float(t_twin[-1]))
        longer = t_raw[1:] - t_raw[:-1] > stale_s
        if np.count_nonzero(longer):
            gaps += [(float(t_twin[g]), float(t_raw[g + 1] - t_raw[g])) for g in np.flatnonzero(longer)]
        for t0, gap in gaps:
            self._pending_events += self.monitor.stale(t0 + stale_s, True)
            self._pending_events += self.monitor.stale(t0 + gap, False)

    def feed(self, sample: Sample) -> list[Output]:
        vals = np.array([sample.values()], dtype=float)
        f = np.array([[bool(sample.fault >> i & 1) for i in range(N_CH)]])
        return self.feed_arrays(np.array([sample.seq]), np.array([sample.t_s]), vals, f)

    def flush(self) -> list[Output]:
        out = self._run(self.blocks.flush())
        if self.verdicts is not None:  # the last cycle's verdict rides on the last output
            final = self.verdicts.finish()
            if final and out:
                out[-1].events.extend(final)
            elif final and self._last_block is not None:
                out.append(Output(self.name, self._last_block, None, final, self.monitor.flags,
                                  self.baseline.leak_coeff_40c, self.monitor.expected_eta_o))
        return out

    def tick(self, now_s: float) -> list[Output]:
        """The caller's clock ``now_s`` (live: a monotonic wall clock, the same one at every
        call): samples that came since the last tick were heard now; while none has come for
        ``stale_s``, stale is raised (once) and each tick is an output with the stale flag, the
        last estimate held, at twin time last sample + silence (stale clears with the next block)."""
        if self.samples != self._rx_samples or not math.isfinite(self._rx_s):
            self._rx_samples, self._rx_s = self.samples, now_s
            return []
        silent = now_s - self._rx_s
        if self.samples == 0 or silent <= self.config.stale_s or not math.isfinite(self.last_t):
            return []
        t = self.last_t + silent
        events = self.monitor.stale(t, True)  # empty while already stale
        if events:
            self._stale_samples = self.samples
        # one output per state period of the silence so far (at most 50 a tick: a stalled
        # caller does not get a burst), the raise riding on the last
        per = self.config.state_period_s
        lo = max(self._tick_t, self.last_t + self.config.stale_s)
        k1 = math.floor(t / per + 1e-9)
        k0 = max(math.floor(lo / per + 1e-9) + 1, k1 - 49)
        times = [k * per for k in range(k0, k1 + 1)] or ([t] if events else [])
        if not times:
            return []
        self._tick_t = times[-1]
        out = [Output(self.name, silent_block(tk), self.last_estimate, [], self.monitor.flags,
                      self.baseline.leak_coeff_40c, self.monitor.expected_eta_o) for tk in times]
        out[-1].events = events
        return out

    def _run(self, blocks: list[Block]) -> list[Output]:
        out = []
        mon, estimator, base, verdicts = self.monitor, self.estimator, self.baseline, self.verdicts
        name, params = self.name, self.params
        for b in blocks:
            resumed = self._pending_events
            if resumed:
                self._pending_events = []
            else:
                resumed = []
            # samples fed since the raise clear it; a partial block flushed at the end of the
            # stream holds samples from before the silence, and nothing has resumed
            if mon.stale_active and self.samples > self._stale_samples:
                resumed += mon.stale(b.t_s, False)
            est = estimator.step(b)
            if est is not None:
                base.observe(est)
                self.last_estimate = est
            events = resumed + mon.update(b, est, base.leak_coeff_40c, base.flow_gain)
            if verdicts is not None:
                events += verdicts.update(b)
            self._last_block = b
            self.blocks_done += 1
            # the derived quantities wait for a sink to ask (Output.derived); the filter's
            # state changes in place, so its acceleration is kept now
            out.append(Output(name, b, est, events, mon.flags, base.leak_coeff_40c,
                              mon.expected_eta_o, None,
                              None if est is None else (params, float(estimator.x[IA]))))
        return out

    def summary(self) -> dict:
        e = self.last_estimate
        d = {"samples": self.samples, "blocks": self.blocks_done,
             "rejected": dict(sorted(self.rejects.items())),
             "alarms": {k: v for k, v in sorted(self.monitor.counts.items()) if v},
             "baseline_leak_coeff_40c": _f(self.baseline.leak_coeff_40c)}
        if self.verdicts is not None:
            d["cycles"] = self.verdicts.summary()
        if e is not None:
            # null where unknown (NaN: nothing measured it for long), each beside its sigma
            d.update({"leak_coeff": _f(e.leak_coeff), "leak_coeff_40c": _f(e.leak_coeff_40c),
                      "leak_coeff_40c_sigma": _f(e.leak_coeff_40c_sigma),
                      "payload_kg": _f(e.payload_kg), "payload_sigma_kg": _f(e.payload_sigma_kg),
                      "eta_v": _f(e.eta_v), "eta_v_sigma": _f(e.eta_v_sigma),
                      "eta_m": _f(e.eta_m), "eta_m_sigma": _f(e.eta_m_sigma),
                      "eta_o": _f(e.eta_o), "eta_o_sigma": _f(e.eta_o_sigma),
                      "flow_gain": _f(e.flow_gain), "flow_gain_sigma": _f(e.flow_gain_sigma),
                      "baseline_flow_gain": _f(self.baseline.flow_gain),
                      "flow_separation": e.flow_separation,
                      # names what the data cannot tell apart, or null
                      "ambiguity": ("flow_gain vs pump leakage" if e.flow_separation == "none"
                                    else None)})
        return d


_f = json_number


def _runs_of_distinct(chunks) -> Iterator[list]:
    """``chunks`` in runs, in order, each run holding an actuator at most once."""
    run: list = []
    names: set[str] = set()
    for c in chunks:
        if c.actuator in names:
            yield run
            run, names = [], set()
        run.append(c)
        names.add(c.actuator)
    if run:
        yield run


def _take_many(acts: list[ActuatorTwin], chunks: list) -> list[tuple | None]:
    """``acts[i]._take`` of ``chunks[i]`` for chunks of distinct actuators, the same results
    and the same state after. The common chunk (a live message: every sequence step 1 and none
    the first of its stream, no silence longer than ``stale_s`` before or in it) is taken with
    the others of its length and configuration in one pass over [chunks, samples] arrays: its
    unwrapped numbers, twin times and the gap check are the same element-wise operations as
    ``SeqUnwrapper.push_many``'s, ``_take``'s and ``_gap_events``' on its row. Any other chunk,
    or one whose arrays are not (samples) and (samples, channels), goes through ``_take``."""
    out: list[tuple | None] = [None] * len(chunks)
    groups: dict[tuple, list[int]] = {}
    for i, (a, c) in enumerate(zip(acts, chunks)):
        n = len(c.seq)
        clock = c.clock or a.config.clock
        if (n < 2 or a.seq.last is None or (clock == "seq" and a._t0 is None)
                or np.shape(c.values) != (n, N_CH)
                or (c.faulty is not None and np.shape(c.faulty) != (n, N_CH))):
            out[i] = a._take(c.seq, c.t_s, c.values, c.faulty, c.clock)
            continue
        u = a.seq
        key = (n, clock, u.modulus, u.max_skip, a.config.stale_s, a.config.block.sample_period_s)
        groups.setdefault(key, []).append(i)
    for (n, clock, mod, max_skip, stale_s, period_s), idx in groups.items():
        k = len(idx)
        ga, gc = [acts[i] for i in idx], [chunks[i] for i in idx]
        seq = np.concatenate([c.seq for c in gc]).astype(np.int64, copy=False).reshape(k, n)
        t = np.concatenate([c.t_s for c in gc]).astype(float, copy=False).reshape(k, n)
        # SeqUnwrapper.push_many's first step and the rest's, row by row
        d0 = seq[:, 0] - np.array([a.seq.last for a in ga], dtype=np.int64)
        step = seq[:, 1:] - seq[:, :-1]
        if mod:
            d0 %= mod
            step %= mod
        ok = (d0 >= 1) & (d0 <= max_skip) & ~np.any(step - 1, axis=1)
        u = (np.array([a.seq.value for a in ga], dtype=np.int64) + d0)[:, None] + np.arange(n)
        if clock == "seq":
            t0 = np.array([a._t0 for a in ga])
            u0 = np.array([a._u0 for a in ga], dtype=np.int64)
            ts = seq_clock_times(t0[:, None], u0[:, None], u, period_s)
        else:
            ts = t
        # _gap_events: the silence before the row and those inside it
        prev = np.array([math.nan if a._raw_last is None else a._raw_last[0] for a in ga])
        gap = (t[:, 0] - prev > stale_s) | np.any(t[:, 1:] - t[:, :-1] > stale_s, axis=1)
        values = np.concatenate([c.values for c in gc]).astype(float, copy=False).reshape(k, n, N_CH)
        rows = zip(idx, ga, gc, ok.tolist(), gap.tolist(), seq[:, -1].tolist(), u[:, -1].tolist(),
                   t[:, -1].tolist(), ts[:, -1].tolist(), u, t, ts, values)
        for i, a, c, good, silent, s_last, u_last, t_last, ts_last, u_r, t_r, ts_r, v_r in rows:
            if not good:  # a repeat, a jump or a skip: the unwrapper's own loop
                out[i] = a._take(c.seq, c.t_s, c.values, c.faulty, c.clock)
                continue
            a.seq._advance(s_last, u_last, t_last)
            if silent:
                a._gap_events(t_r, ts_r)
            else:
                a._raw_last = (t_last, ts_last)
            a.samples += n
            a.last_t = ts_last
            f = None if c.faulty is None else np.asarray(c.faulty, dtype=bool)
            out[i] = (u_r, ts_r, v_r, f)
    return out


class Twin:
    """Many actuators, each with its own filter, created on first sight."""

    def __init__(self, params: Params, config: TwinConfig | None = None,
                 params_for: dict[str, Params] | None = None) -> None:
        self.params = params
        self.config = config or TwinConfig()
        self.params_for = params_for or {}
        self.baselines: dict[str, float] = {}  # actuator -> healthy C_t at 40 C, skips learning
        self.actuators: dict[str, ActuatorTwin] = {}

    def actuator(self, name: str) -> ActuatorTwin:
        a = self.actuators.get(name)
        if a is None:
            cfg = self.config
            if name in self.baselines:
                cfg = replace(cfg, baseline_leak_40c=self.baselines[name])
            a = ActuatorTwin(name, self.params_for.get(name, self.params), cfg)
            self.actuators[name] = a
        return a

    def feed(self, sample: Sample) -> list[Output]:
        return self.actuator(sample.actuator).feed(sample)

    def feed_arrays(self, name: str, seq, t_s, values, faulty=None, clock=None) -> list[Output]:
        return self.actuator(name).feed_arrays(seq, t_s, values, faulty, clock)

    def feed_many(self, chunks) -> list[list[Output]]:
        """``feed_arrays`` of each of ``chunks`` (``SampleColumns``-like: actuator, seq, t_s,
        values, faulty, clock), the outputs of each in a list of its own: the same outputs as
        feeding them one by one (tests/test_feed_many.py). The chunks are taken in runs that
        hold each actuator once (an actuator's second chunk first finishes the run before it).
        A run's chunks of consecutive samples are taken together (``_take_many``), and those
        that are whole blocks of an actuator with nothing buffered (a live worker's messages
        of 20 samples, one or a few of each actuator a drain) have their blocks built together,
        grouped by their number (``blocks.whole_blocks``); the rest as ``feed_arrays`` does."""
        out: list[list[Output]] = []
        for run in _runs_of_distinct(chunks):
            acts = [self.actuator(c.actuator) for c in run]
            taken = _take_many(acts, run)
            whole: dict[tuple[int, int], list[tuple[int, ActuatorTwin, tuple]]] = {}
            blocks: dict[int, list[Block]] = {}
            for i, (a, tk) in enumerate(zip(acts, taken)):
                if tk is None:
                    continue
                m = a.blocks.takes_whole(tk[0])
                if m:  # grouped by configuration and number of blocks
                    whole.setdefault((id(a.blocks.config), m), []).append((i, a, tk))
                else:
                    blocks[i] = a.blocks.feed(*tk)
            for group in whole.values():
                # [k, rows(, channels)] by one concatenate each (np.stack costs a Python call a row)
                k = len(group)
                u = np.concatenate([tk[0] for _, _, tk in group]).reshape(k, -1)
                t = np.concatenate([tk[1] for _, _, tk in group]).reshape(k, -1)
                v = np.concatenate([tk[2] for _, _, tk in group]).reshape(k, -1, N_CH)
                if all(tk[3] is None for _, _, tk in group):
                    f = np.zeros(v.shape, dtype=bool)
                else:
                    f = np.concatenate([np.zeros(tk[2].shape, dtype=bool) if tk[3] is None
                                        else tk[3] for _, _, tk in group]).reshape(v.shape)
                built = whole_blocks([a.blocks for _, a, _ in group], u, t, v, f)
                for (i, _, _), bl in zip(group, built):
                    blocks[i] = bl
            out += [[] if tk is None else a._run(blocks.pop(i))
                    for i, (a, tk) in enumerate(zip(acts, taken))]
        return out

    def tick(self, now_s: float) -> list[Output]:
        """Outputs of the time passing (``ActuatorTwin.tick``): stale raised, and the stale
        state at each tick while an input stays silent. Live services call it ~10 times a
        second with their own clock; replays need not (silences inside the data are judged on
        the data's times)."""
        out: list[Output] = []
        for a in self.actuators.values():
            out += a.tick(now_s)
        return out

    def flush(self) -> list[Output]:
        out: list[Output] = []
        for a in self.actuators.values():
            out += a.flush()
        return out

    def summary(self) -> dict:
        return {name: a.summary() for name, a in sorted(self.actuators.items())}

