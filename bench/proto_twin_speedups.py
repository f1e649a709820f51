"""Prototype of the proposed twin/*.py speed-ups, measured against the code as it is.

    python -m bench.proto_twin_speedups [SECONDS] [ROUNDS]

twin/ is not edited: the proposals are applied here by replacing four functions at run time,
and the same recording (bench nominal, SECONDS long, default 120) is run through the replay
path (ReplaySource -> Pipeline -> Twin, no sinks) alternately with the original and the patched
functions, ROUNDS times (default 3). Reported: median CPU time of each (process time, so
other jobs on the machine count less), and the largest difference of the estimates (eta_v,
eta_m, payload, leak coefficient) and whether the events are identical.

Proposals (see the report of issue #5):
1. ``SeqUnwrapper.push_many``: the common case (every step 1..max_skip) as one numpy cumsum;
   the per-sample loop only for a chunk with a jump or repeat.
2. ``Estimator._update``: with the optimal gain, the written-out Joseph form
   P - K PH' - PH K' + S K K' equals P - PH PH' / S exactly: one outer product (by
   broadcasting, not ``np.outer``'s wrapper) instead of three.
3. ``Estimator._sanitise``: one ``math.isfinite`` of a sum instead of two ``np.all(np.isfinite)``;
   symmetrise only when needed (P stays symmetric by construction with 2.).
4. ``EnvelopeMonitor.expected``: Eqs. (7)-(9) in scalar ``math`` instead of numpy on 0-d arrays.
5. ``Estimator._predict``: F cached with Q for the block period (no ``np.eye`` per block).
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np

from twin import envelope as env_mod
from twin import estimator as est_mod
from twin import service as svc_mod

ORIG = {
    "push_many": svc_mod.SeqUnwrapper.push_many,
    "_update": est_mod.Estimator._update,
    "_sanitise": est_mod.Estimator._sanitise,
    "expected": env_mod.EnvelopeMonitor.expected,
    "_predict": est_mod.Estimator._predict,
}


def push_many(self, seq, t_raw=None, rejects=None):
    seq = np.asarray(seq, dtype=np.int64)
    n = len(seq)
    if n and self.last is not None:
        prev = np.empty(n, dtype=np.int64)
        prev[0] = self.last
        prev[1:] = seq[:-1]
        d = seq - prev
        if self.modulus:
            d %= self.modulus
        if d.min() >= 1 and d.max() <= self.max_skip:
            out = self.value + np.cumsum(d)
            self._candidate = None
            self.last = int(seq[-1])
            self.last_t = float(t_raw[-1]) if t_raw is not None else math.nan
            self.value = int(out[-1])
            return out
    return ORIG["push_many"](self, seq, t_raw, rejects)


def _update(self, name, y, H, R, informs, gate=None):
    if not (math.isfinite(y) and math.isfinite(R)):
        return False
    P = self.P
    PHt = P @ H
    S = float(H @ PHt) + R
    if not S > 0:
        return False
    if y * y / S > (self.cfg.gate if gate is None else gate):
        self._reject_run[name] += 1
        self.rejects[name] += 1
        if self._reject_run[name] < self.cfg.gate_reset:
            return False
        for i in informs:
            P[i, i] = max(P[i, i], est_mod.RESET_VAR[i])
        PHt = P @ H
        S = float(H @ PHt) + R
    self._reject_run[name] = 0
    dx = PHt * (y / S)
    big = max(abs(dx[est_mod.ICT]), abs(dx[est_mod.ICP]))
    if big > self.cfg.max_log_step:
        dx *= self.cfg.max_log_step / big
    self.x += dx
    P -= PHt[:, None] * (PHt[None, :] / S)
    return True


def _sanitise(self):
    self._clamp()
    P = self.P
    if not (math.isfinite(float(self.x.sum())) and math.isfinite(float(P.sum()))):
        self.started = False
        return
    d = P.diagonal()
    if d.min() <= 0:
        self.P = P + np.diag(np.where(d <= 0, 1e-12 - d, 0.0))


def expected(self, p_pa, t_c):
    e, fl = self.emap, self.fluid
    if not (math.isfinite(p_pa) and math.isfinite(t_c)):
        return ORIG["expected"](self, p_pa, t_c)
    p_term = p_pa - e.ref_pa if e.form == "offset" else p_pa
    ev = e.eta_v0 * (1.0 - e.k_p * p_term / e.rated_pa) * (1.0 - e.k_temp * (t_c - e.ref_temp_c))
    ev = min(max(ev, 1e-6), 1.0)
    r = math.exp(-fl.alpha_per_c * (t_c - e.ref_temp_c))
    term = r - 1.0 if e.form == "offset" else r
    em = min(max(e.eta_m0 * (1.0 - e.k_mu * term), 1e-6), 1.0)
    return float(ev * em)


def _predict(self, dt):
    # F and Q cached per dt (blocks come at a fixed 20 ms): no np.eye and no Q rebuild per block
    if abs(dt - self._q_dt) < 1e-9 and getattr(self, "_F", None) is not None:
        F = self._F
        self.x = F @ self.x
        self.P = F @ self.P @ F.T + self._q
        return
    ORIG["_predict"](self, dt)
    F = np.eye(8)
    F[est_mod.IX, est_mod.IV] = dt
    F[est_mod.IX, est_mod.IA] = 0.5 * dt * dt
    F[est_mod.IV, est_mod.IA] = dt
    self._F = F


PATCHES = {"push_many": (svc_mod.SeqUnwrapper, push_many),
           "_update": (est_mod.Estimator, _update),
           "_sanitise": (est_mod.Estimator, _sanitise),
           "expected": (env_mod.EnvelopeMonitor, expected),
           "_predict": (est_mod.Estimator, _predict)}


def apply(names=None, on: bool = True) -> None:
    for n, (cls, fn) in PATCHES.items():
        if names is None or n in names:
            setattr(cls, n, fn if on else ORIG[n])


def run_file(path) -> tuple[float, np.ndarray, list]:
    from adapters.pipeline import Pipeline
    from adapters.replay_source import ReplaySource
    from twin.params import Params
    from twin.service import Twin

    rows, events = [], []

    class Collect:
        def handle(self, outs):
            for o in outs:
                events.extend(e.as_dict() for e in o.events)
                e = o.estimate
                if e is not None:
                    rows.append((e.eta_v, e.eta_m, e.payload_kg, e.leak_coeff_40c))

        def close(self):
            pass

    src = ReplaySource(path)
    chunks = list(src)  # reading is not what is compared
    t0 = time.process_time()
    pipe = Pipeline(Twin(Params()), [Collect()])
    for _, c in chunks:
        pipe.push(c)
    pipe.finish()
    return time.process_time() - t0, np.array(rows), events


def main(argv: list[str]) -> dict:
    from bench import common as C

    secs = float(argv[0]) if argv else 120.0
    rounds = int(argv[1]) if len(argv) > 1 else 3
    log = C.bench_log(secs)
    res: dict[str, list[float]] = {"original": []}
    for name in list(PATCHES) + ["all"]:
        res[name] = []
    base = None
    diffs = {}
    for _ in range(rounds):
        apply(on=False)
        t, rows, ev = run_file(log)
        res["original"].append(t)
        base = (rows, ev)
        for name in list(PATCHES) + ["all"]:
            apply(on=False)
            apply(None if name == "all" else [name])
            t, rows2, ev2 = run_file(log)
            apply(on=False)
            res[name].append(t)
            rel = np.abs(rows2 - base[0]) / np.maximum(np.abs(base[0]), 1e-30)
            diffs[name] = {"max_rel_diff": float(rel.max()), "events_equal": ev2 == base[1],
                           "blocks": len(rows2)}
    med = {k: C.median(v) for k, v in res.items() if v}
    out = {"seconds": secs, "rounds": rounds, "cpu_s": res, "median_cpu_s": med,
           "gain_vs_original": {k: 1 - med[k] / med["original"] for k in med if k != "original"},
           "diffs": diffs, "loadavg": C.loadavg()}
    for k in med:
        print(f"{k:<12} {med[k]:7.2f} s  gain {100 * (1 - med[k] / med['original']):5.1f} %  "
              f"{diffs.get(k, '')}")
    return out


if __name__ == "__main__":
    import json

    doc = main(sys.argv[1:])
    from bench import common as C

    C.write_result("proto_twin_speedups", {"command": "python -m bench.proto_twin_speedups "
                                           + " ".join(sys.argv[1:]), **doc}, False)
    json.dump(doc["median_cpu_s"], sys.stdout)
