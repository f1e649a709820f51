"""Benchmark: the compiled EKF kernels against numpy's on the accuracy runs' family of circuits.

    python -m benchmarks.kernel_agreement [--quick] [--plants N] [--first S] [--kinds a,b]

(default: plants 0-4 under every scenario kind, 40 members; quick: plant 0's seal step)

Each plant of ``hydrotwin.twin.plant.family`` (the draws ``benchmarks/circuit_family.py`` grades)
runs through bench, DBC frames and decoder into two twins alike but for their kernels
(``TwinConfig(kernels="numpy")`` and ``"numba"``; the plant is integrated once, its recording
replayed to the second). Reported: the members whose events differ (kind, state, severity and
time), whose summaries differ beyond 1e-9 relative, and the largest difference of each estimate
over all blocks, relative (with the absolute floors of ``tests/test_ekf_kernels.py`` for the
piston's position and speed, which pass through zero).
"""

from __future__ import annotations

import math

import numpy as np

from benchmarks import common as C
from hydrotwin.adapters.rig.evaluation import EST_KEYS, run_member
from hydrotwin.twin.actuator import TwinConfig
from hydrotwin.twin.plant.family import KINDS, draw

# the kernels' estimates agree to REL relative, or to these absolute floors for the piston's
# position and speed, which pass through zero (tests/test_ekf_kernels.py says what was measured)
REL = 1e-9
FLOORS = {"x_m": 1e-12, "v_m_per_s": 1e-9}


def close(a, b, name: str = "", floors: dict = FLOORS) -> bool:
    """Two estimates agree: equal, both NaN, or within ``REL`` relative or ``floors[name]``."""
    if isinstance(a, float) or isinstance(b, float):
        a, b = float(a), float(b)
        if math.isnan(a) or math.isnan(b):
            return math.isnan(a) and math.isnan(b)
        return a == b or abs(a - b) <= max(REL * max(abs(a), abs(b)), floors.get(name, 0.0))
    return a == b


def _events(g) -> list[tuple]:
    return [(round(e.t, 6), e.kind, e.state, e.severity) for e in g.events]


def _summary_diff(a, b, path="") -> list[str]:
    """Where two summaries differ beyond 1e-9 relative (NaN equal to NaN)."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = [f"{path}.{k}: missing" for k in set(a) ^ set(b)]
        for k in set(a) & set(b):
            out += _summary_diff(a[k], b[k], f"{path}.{k}")
        return out
    if isinstance(a, float) and isinstance(b, float):
        return [] if close(a, b) else [f"{path}: {a!r} != {b!r}"]
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)) and len(a) == len(b):
        return [d for i, (u, v) in enumerate(zip(a, b)) for d in _summary_diff(u, v, f"{path}[{i}]")]
    return [] if a == b else [f"{path}: {a!r} != {b!r}"]


def compare(kind: str, seed: int) -> dict:
    m = draw(kind, seed)
    g = {k: run_member(m, config=TwinConfig(kernels=k)) for k in ("numpy", "numba")}
    a, b = g["numpy"], g["numba"]
    worst = {}
    for k in EST_KEYS:
        u, v = a.est[k], b.est[k]
        both = np.isfinite(u) & np.isfinite(v)
        nan_mismatch = int(np.sum(np.isnan(u) != np.isnan(v)))
        d = np.abs(u[both] - v[both])
        scale = np.maximum(np.abs(u[both]), np.abs(v[both]))
        excess = d - np.maximum(REL * scale, FLOORS.get(k, 0.0))
        rel = d / np.where(scale > 0, scale, 1.0)
        worst[k] = {"max_rel": float(rel.max()) if rel.size else 0.0,
                    "max_abs": float(d.max()) if d.size else 0.0,
                    "beyond": int(np.sum(excess > 0)), "nan_mismatch": nan_mismatch}
    return {"kind": kind, "seed": seed, "blocks": len(a.t), "same_blocks": len(a.t) == len(b.t),
            "events": len(a.events), "same_events": _events(a) == _events(b),
            "summary_diff": _summary_diff(a.summary, b.summary), "estimates": worst}


def main(argv=None) -> dict:
    ap = C.argparser(__doc__.splitlines()[0])
    ap.add_argument("--plants", type=int)
    ap.add_argument("--first", type=int, default=0)
    ap.add_argument("--kinds", help=f"scenario kinds (default all: {','.join(KINDS)}; quick: seal-step)")
    a = ap.parse_args(argv)
    plants = a.plants or (1 if a.quick else 5)
    kinds = a.kinds.split(",") if a.kinds else (["seal-step"] if a.quick else list(KINDS))
    rows = []
    for seed in range(a.first, a.first + plants):
        for kind in kinds:
            r = compare(kind, seed)
            rows.append(r)
            bad = [k for k, w in r["estimates"].items() if w["beyond"] or w["nan_mismatch"]]
            print(f"{kind:>16} {seed:3d}: {r['blocks']} blocks, {r['events']} events "
                  f"{'same' if r['same_events'] else 'DIFFER'}, summary "
                  f"{'same' if not r['summary_diff'] else r['summary_diff'][:3]}, "
                  f"estimates beyond tolerance: {bad or 'none'}", flush=True)
    n = len(rows)
    same_ev = sum(r["same_events"] and r["same_blocks"] for r in rows)
    same_sm = sum(not r["summary_diff"] for r in rows)
    within = sum(all(not w["beyond"] and not w["nan_mismatch"] for w in r["estimates"].values())
                 for r in rows)
    worst_rel = {k: max(r["estimates"][k]["max_rel"] for r in rows) for k in EST_KEYS}
    top = sorted(worst_rel.items(), key=lambda kv: -kv[1])[:4]
    figs = [
        C.figure("members with the same events (numba against numpy)", f"{n} of {n}", same_ev,
                 "members", same_ev == n),
        C.figure("... with the same summary (1e-9 relative)", f"{n} of {n}", same_sm, "members",
                 same_sm == n),
        C.figure("... every estimate within tolerance", f"{n} of {n}", within, "members",
                 within == n, worst_relative=dict(top)),
    ]
    doc = {"command": "python -m benchmarks.kernel_agreement" + (" --quick" if a.quick else "")
           + (f" --plants {a.plants}" if a.plants else "") + (f" --first {a.first}" if a.first else ""),
           "kinds": kinds, "plants": plants, "rows": rows, "worst_relative": worst_rel,
           "figures": figs}
    return C.publish("kernel_agreement", "Compiled kernels against numpy's on the circuit family",
                     doc, a.quick)


if __name__ == "__main__":
    main()
