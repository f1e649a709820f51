"""Grading the twin on bench truth: scenario -> sensors -> DBC frames -> decoder -> twin.

The stream goes through the real wire format (the bench's vectorised DBC packer, then the
vectorised decoder), so what is graded is what a bench following the DBC contract would give.
``run_graded`` returns the estimates and the truth at the same block times plus every event;
the checks of the accuracy table (README, ``tests/test_accuracy.py``) are functions here too,
so the test and ``hydrotwin benchmark accuracy`` print and assert the same figures.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass, field, replace
from types import SimpleNamespace

import numpy as np

from hydrotwin.twin import physics as ph
from hydrotwin.twin.params import Params
from hydrotwin.twin.plant.sensors import SensorSpec, default_specs
from hydrotwin.twin.actuator import Twin, TwinConfig
from hydrotwin.twin.estimator import SEPARATIONS

from hydrotwin.adapters.can.codec import PACKERS
from hydrotwin.adapters.rig.runner import DRIVE_EVERY, WRONG_DLC, Bench
from hydrotwin.adapters.can.layout import DRIVE, LAYOUT, MOTION, PRESSURE
from hydrotwin.adapters.runtime.decode import can_array_columns

TRUTH_KEYS = ("eta_v", "eta_m", "payload_kg", "leak_coeff_40c_m3_per_s_pa", "leak_coeff_m3_per_s_pa",
              "t_oil_c", "p_pump_pa", "x_m", "phase_code", "valve_cmd")
EST_KEYS = ("eta_v", "eta_m", "eta_o", "payload_kg", "leak_coeff_40c", "leak_coeff", "x_m",
            "t_oil_c", "p_pump_pa", "loaded", "eta_v_sigma", "eta_m_sigma", "eta_o_sigma",
            "payload_sigma_kg", "leak_log_sigma", "flow_gain", "flow_gain_sigma", "separation")


@dataclass
class Graded:
    scenario: str
    seed: int
    t: np.ndarray  # block times (mid) of the estimates
    est: dict[str, np.ndarray]
    truth: dict[str, np.ndarray]  # at the same times
    events: list = field(default_factory=list)
    summary: dict = field(default_factory=dict)
    baseline: float = math.nan

    def raised(self, kind: str, severity: str | None = None) -> list:
        return [e for e in self.events if e.kind == kind and e.state == "raised"
                and (severity is None or e.severity == severity)]

    def first_raise(self, kind: str, severity: str | None = None) -> float:
        r = self.raised(kind, severity)
        return r[0].t if r else math.inf

    def crossing(self, key: str, level: float, after: float = -math.inf, mask=None) -> float:
        """First block time at or after ``after`` where truth ``key`` exceeds ``level``."""
        v = self.truth[key]
        ok = (v > level) & (self.t >= after)
        if mask is not None:
            ok &= mask
        i = np.flatnonzero(ok)
        return float(self.t[i[0]]) if len(i) else math.inf


def biased_specs(bias: dict[str, float] | None = None, gain: dict[str, float] | None = None
                 ) -> dict[str, SensorSpec]:
    """Default sensors with constant biases (SI) and gain errors, e.g. a 0.5 % flow meter."""
    specs = default_specs()
    for name, b in (bias or {}).items():
        specs[name] = replace(specs[name], bias=b)
    for name, g in (gain or {}).items():
        specs[name] = replace(specs[name], gain=g)
    return specs


class FrameArrays:
    """A bench chunk as frame arrays (ids, data[N,8], dlc, timestamps) in send order, with the
    chunk's lost and wrong-length frames applied: the DBC packing without can.Message objects."""

    def __init__(self, node: int = 1) -> None:
        self.packers = (PACKERS[PRESSURE], PACKERS[MOTION], PACKERS[DRIVE])
        self.ids = [LAYOUT[m].frame_id(node) for m in (PRESSURE, MOTION, DRIVE)]

    def encode(self, chunk):
        n = len(chunk.seq)
        di = np.flatnonzero(chunk.drive)
        parts = []
        for k, (packer, fid) in enumerate(zip(self.packers, self.ids)):
            rows = di if k == 2 else np.arange(n)
            seq = chunk.seq[rows] // DRIVE_EVERY if k == 2 else chunk.seq[rows]
            raw = np.frombuffer(packer.pack_rows(chunk.values[rows], chunk.faulty[rows], seq),
                                np.uint8).reshape(-1, 8)
            keep = ~chunk.lost[rows, k]
            dlc = np.where(chunk.bad_length[rows, k], WRONG_DLC, 8)
            # send order within a sample: drive, pressure, motion
            order = rows * 3 + (0 if k == 2 else k + 1)
            parts.append((order[keep], np.full(keep.sum(), fid), raw[keep], dlc[keep],
                          chunk.t_s[rows][keep]))
        order = np.concatenate([p[0] for p in parts])
        srt = np.argsort(order, kind="stable")
        ids, data, dlc, ts = (np.concatenate([p[i] for p in parts])[srt] for i in range(1, 5))
        data = data.copy()
        for i in np.flatnonzero(dlc < 8):
            data[i, dlc[i]:] = 0
        return ids.astype(np.int64), data, dlc.astype(np.int64), ts, np.zeros(len(ids), np.uint8)


class _RecordedPlant:
    """Plays back a plant run recorded by ``_RecordingPlant``: the same truth, no solver."""

    def __init__(self, plant, first: dict, chunks: list[dict]) -> None:
        self.scenario, self.params = plant.scenario, plant.params
        self._first = SimpleNamespace(**{k: v[0] for k, v in first.items()})
        self._chunks = list(chunks)

    def truth(self):
        return self._first

    def run(self, duration_s: float) -> dict:
        return self._chunks.pop(0)


class _RecordingPlant:
    """Wraps a real plant and keeps what it produced, for a second sensor draw on the same run."""

    def __init__(self, plant) -> None:
        self.inner = plant
        self.scenario, self.params = plant.scenario, plant.params
        self.first: dict = {}
        self.chunks: list[dict] = []

    def truth(self):
        tr = self.inner.truth()
        from hydrotwin.twin.plant.simulator import TRUTH_FIELDS
        self.first = {f: np.array([getattr(tr, f)]) for f in TRUTH_FIELDS if f != "phase"}
        return tr

    def run(self, duration_s: float) -> dict:
        out = self.inner.run(duration_s)
        self.chunks.append(out)
        return out


# the plant's run depends on the scenario, not on the sensors: graded variants of one scenario
# (other seeds, biased sensors) reuse it (the last two runs are kept, ~250 MB each at most)
_PLANT_RUNS: OrderedDict = OrderedDict()


def aligned(t_rows, est_rows, truth_t, truth_cols) -> tuple[np.ndarray, dict, dict]:
    """Block times, estimates per ``EST_KEYS`` and the truth at those times (the truth row at
    or just after each block time)."""
    t = np.array(t_rows)
    E = np.array(est_rows).reshape(-1, len(EST_KEYS))
    est = {k: E[:, i] for i, k in enumerate(EST_KEYS)}
    tt = np.concatenate(truth_t)
    idx = np.clip(np.searchsorted(tt, t), 0, len(tt) - 1)
    return t, est, {k: np.concatenate(v)[idx] for k, v in truth_cols.items()}


def run_graded(scenario, seed: int = 1, specs: dict[str, SensorSpec] | None = None,
               duration_s: float | None = None, params: Params | None = None,
               config: TwinConfig | None = None, chunk_s: float = 10.0) -> Graded:
    """Run the scenario through bench, frames and twin; collect estimates and truth."""
    bench = Bench(params, scenario, seed=seed, specs=specs)
    key = (repr(bench.scenario), repr(bench.plant.params), duration_s, chunk_s)
    recorded = _PLANT_RUNS.get(key)
    if recorded is not None:
        bench.plant = _RecordedPlant(bench.plant, *recorded)
    else:
        bench.plant = _RecordingPlant(bench.plant)
    enc = FrameArrays(node=1)
    p = bench.plant.params
    twin = Twin(p, config or TwinConfig())
    name = "node1"
    est_rows: list[tuple] = []
    t_rows: list[float] = []
    truth_t: list[np.ndarray] = []
    truth_cols: dict[str, list[np.ndarray]] = {k: [] for k in TRUTH_KEYS}
    events: list = []
    for chunk in bench.chunks(duration_s, chunk_s):
        ids, data, dlc, ts, fl = enc.encode(chunk)
        cols, _rej = can_array_columns(ids, data, dlc, ts, fl, [1])
        truth_t.append(chunk.t_s)
        for k in TRUTH_KEYS:
            truth_cols[k].append(np.asarray(chunk.truth[k], dtype=float))
        for c in cols:
            for o in twin.feed_arrays(name, c.seq, c.t_s, c.values, c.faulty, c.clock):
                events += o.events
                if o.estimate is not None:
                    e = o.estimate
                    t_rows.append(e.t_s)
                    est_rows.append(tuple(float(getattr(e, k)) for k in EST_KEYS[:-1])
                                    + (float(SEPARATIONS.index(e.flow_separation)),))
    for o in twin.flush():
        events += o.events
    if isinstance(bench.plant, _RecordingPlant):
        _PLANT_RUNS[key] = (bench.plant.first, bench.plant.chunks)
        while len(_PLANT_RUNS) > 2:
            _PLANT_RUNS.popitem(last=False)
    t, est, truth = aligned(t_rows, est_rows, truth_t, truth_cols)
    a = twin.actuators[name]
    return Graded(bench.scenario.name, seed, t, est, truth, events, a.summary(),
                  a.baseline.leak_coeff_40c)


# ------------------------------------------------------------------------------ the checks

ALARM_KINDS = ("leakage", "efficiency", "over_temperature", "over_pressure")


def map_eta_o(g: Graded, params: Params) -> np.ndarray:
    """eta_o the map expects at the true pump pressure and oil temperature."""
    return ph.efficiency_map(g.truth["p_pump_pa"], g.truth["t_oil_c"], params.efficiency,
                             params.fluid)[2]


def loaded_mask(g: Graded, settle_s: float = 20.0) -> np.ndarray:
    return (g.est["loaded"] > 0.5) & (g.t > g.t[0] + settle_s)


def efficiency_errors(g: Graded) -> dict[str, float]:
    """Median |estimate - truth| over loaded blocks, for eta_v, eta_m, eta_o."""
    m = loaded_mask(g)
    tv, tm = g.truth["eta_v"][m], g.truth["eta_m"][m]
    return {"eta_v": float(np.median(np.abs(g.est["eta_v"][m] - tv))),
            "eta_m": float(np.median(np.abs(g.est["eta_m"][m] - tm))),
            "eta_o": float(np.median(np.abs(g.est["eta_o"][m] - tv * tm)))}


def _left_out_after(g: Graded, ok: np.ndarray, changed: np.ndarray, span_s: float) -> np.ndarray:
    """``ok`` without the ``span_s`` after each block where ``changed`` (one per block
    transition, as ``np.diff`` gives) is true."""
    ok = ok.copy()
    for tc in g.t[np.flatnonzero(changed) + 1]:
        ok &= ~((g.t >= tc) & (g.t < tc + span_s))
    return ok


def payload_error(g: Graded, settle_s: float = 20.0, after_change_s: float = 5.0) -> float:
    """Median relative payload error, leaving out ``after_change_s`` after each true change."""
    tr = g.truth["payload_kg"]
    ok = _left_out_after(g, g.t > g.t[0] + settle_s, np.diff(tr) != 0, after_change_s)
    return float(np.median(np.abs(g.est["payload_kg"][ok] / tr[ok] - 1.0)))


def leak_ratio_truth(g: Graded) -> np.ndarray:
    """True C_t at 40 C over its healthy (first) value."""
    tr = g.truth["leak_coeff_40c_m3_per_s_pa"]
    return tr / tr[0]


# ------------------------------------------------------------------ honest uncertainty, family

COVERAGE_KEYS = ("eta_v", "eta_m", "eta_o", "payload", "leak_40c")


# a seal step is given this long to be seen (the seal-step target: an alarm within 10 s)
SEAL_STEP_DETECTION_S = 10.0


def coverage(g: Graded, after_s: float = 30.0, after_change_s: float = 5.0,
             after_step_s: float = SEAL_STEP_DETECTION_S) -> dict[str, float]:
    """Fraction of the blocks after the baseline (``after_s`` from the first) where the truth
    lies within +-2 sigma of the estimate, for eta_v, eta_m, eta_o, payload and C_t at 40 C (in
    log space: C_t's sigma is relative). Unknown estimates (NaN) count as not covered.

    A step of the truth is left out for the time it is given to be seen: payload
    ``after_change_s`` after each true change (as ``payload_error``), C_t ``after_step_s``
    after each step (a change by more than 2x from one block to the next: a seal that fails at
    once; a wearing seal changes by parts per million a block and is counted throughout). No
    estimate covers a 20x step before a hold has seen it, and a random walk wide enough to
    would leave C_t's sigma saying nothing; ``after_step_s=0`` counts every block."""
    ok = g.t > g.t[0] + after_s
    tv, tm = g.truth["eta_v"], g.truth["eta_m"]
    tr = g.truth["payload_kg"]
    pay_ok = _left_out_after(g, ok, np.diff(tr) != 0, after_change_s)
    jump = np.abs(np.diff(np.log(g.truth["leak_coeff_40c_m3_per_s_pa"])))
    ct_ok = _left_out_after(g, ok, jump > math.log(2.0), after_step_s)
    e = g.est
    with np.errstate(invalid="ignore", divide="ignore"):
        hits = {
            "eta_v": np.abs(e["eta_v"] - tv) <= 2 * e["eta_v_sigma"],
            "eta_m": np.abs(e["eta_m"] - tm) <= 2 * e["eta_m_sigma"],
            "eta_o": np.abs(e["eta_o"] - tv * tm) <= 2 * e["eta_o_sigma"],
            "payload": np.abs(e["payload_kg"] - tr) <= 2 * e["payload_sigma_kg"],
            "leak_40c": np.abs(np.log(e["leak_coeff_40c"] / g.truth["leak_coeff_40c_m3_per_s_pa"]))
            <= 2 * e["leak_log_sigma"],
        }
    out = {}
    for k, h in hits.items():
        sel = pay_ok if k == "payload" else ct_ok if k == "leak_40c" else ok
        out[k] = float(np.mean(h[sel])) if sel.any() else math.nan
    return out


def run_member(member, seed: int | None = None, config: TwinConfig | None = None) -> Graded:
    """One plant of ``hydrotwin.twin.plant.family`` through bench, frames and twin (the twin
    is told the plant's parameters, as a user configures their machine; its config is the
    default one for every plant)."""
    return run_graded(member.scenario, seed=member.seed if seed is None else seed,
                      specs=member.specs, duration_s=member.duration_s, config=config)


def healthy_errors(g: Graded, settle_s: float = 30.0) -> dict[str, float]:
    """Worst |estimate - truth| of eta_v and eta_m over loaded blocks after ``settle_s``,
    taken on a 10 s running median (single blocks carry noise the table is not about)."""
    m = loaded_mask(g, settle_s)
    out = {}
    for k in ("eta_v", "eta_m"):
        err = np.abs(g.est[k][m] - g.truth[k][m])
        n = 500  # 10 s of 20 ms blocks
        if len(err) == 0:
            out[k] = math.nan
            continue
        if len(err) > n:
            err = np.array([np.median(err[i:i + n]) for i in range(0, len(err) - n + 1, n // 5)])
        out[k] = float(np.nanmax(err)) if np.isfinite(err).any() else math.nan
    return out
