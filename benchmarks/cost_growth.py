"""Benchmark 5: how replay cost grows with recording length and with actuator count.

    python -m benchmarks.cost_growth [--quick]

``hydrotwin replay --fast --events --summary`` (no Rerun: the growth of the twin itself) of
1, 10 and 60 min of one node (quick: 10, 30, 60 s) and of 1, 5 and 20 nodes merged by time into
one .log (60 s each; quick: 1, 2, 4 nodes of 10 s). Fits wall = a + b n (a: start-up, measured
as the replay of a 1 s file) and the exponent k of (wall - a) ~ n^k on log-log axes: linear
means k close to 1 (target 0.9 <= k <= 1.1).

Every replay of a run is taken in turn (the 1 s file, the lengths, the node counts), ``--runs``
times, and each figure is the least of its runs: another job's interference only ever adds, and
the shared host's speed drifts by up to 40 % between minutes. Taken one item after another
instead, a slow spell during the first items (the 1 s start-up among them) made a linear cost
look superlinear in the actuator count: an exponent of 1.27 on CPU, where every replay in turn
gives 1.03.
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import numpy as np

from benchmarks import common as C
from benchmarks.replay_throughput import least_in_turn


def exponent(n, t, t0) -> float:
    n = np.asarray(n, float)
    y = np.asarray(t, float) - t0
    if np.any(y <= 0):
        return math.nan
    return float(np.polyfit(np.log(n), np.log(y), 1)[0])


def main(argv=None) -> dict:
    ap = C.argparser(__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int)
    a = ap.parse_args(argv)
    quick = a.quick
    runs = a.runs or (1 if quick else 3)
    lengths = (10.0, 30.0, 60.0) if quick else (60.0, 600.0, 3600.0)
    counts = (1, 2, 4) if quick else (1, 5, 20)
    node_s = 10.0 if quick else 60.0
    node_logs = [C.bench_log(node_s) if n == 1 else C.merged_log(node_s, n) for n in counts]
    logs = [C.bench_log(1.0)] + [C.bench_log(L) for L in lengths] + node_logs
    load = C.loadavg()
    with tempfile.TemporaryDirectory(prefix="ht-growth-") as tmp:
        best = least_in_turn(logs, runs, Path(tmp))
    (start_wall, start_cpu), by_len, by_nodes = best[0], [], []
    for L, (w, c) in zip(lengths, best[1:1 + len(lengths)]):
        by_len.append({"duration_s": L, "wall_s": w, "cpu_s": c})
    for n, (w, c) in zip(counts, best[1 + len(lengths):]):
        by_nodes.append({"nodes": n, "wall_s": w, "cpu_s": c})
    k_len = exponent(lengths, [r["wall_s"] for r in by_len], start_wall)
    k_len_cpu = exponent(lengths, [r["cpu_s"] for r in by_len], start_cpu)
    k_nodes = exponent(counts, [r["wall_s"] for r in by_nodes], start_wall)
    k_nodes_cpu = exponent(counts, [r["cpu_s"] for r in by_nodes], start_cpu)

    def ok(k):
        return None if quick else (0.9 <= k <= 1.1 if math.isfinite(k) else False)

    figs = [
        C.figure("exponent: wall vs recording length", "0.9..1.1 (linear)", k_len, "", ok(k_len)),
        C.figure("exponent: CPU vs recording length", "0.9..1.1 (linear)", k_len_cpu, "", ok(k_len_cpu)),
        C.figure("exponent: wall vs actuator count", "0.9..1.1 (linear)", k_nodes, "", ok(k_nodes)),
        C.figure("exponent: CPU vs actuator count", "0.9..1.1 (linear)", k_nodes_cpu, "", ok(k_nodes_cpu)),
    ]
    for r in by_len:
        figs.append(C.figure(f"replay {r['duration_s']:g} s x1 node: wall", "-", r["wall_s"], "s", None,
                             cpu_s=r["cpu_s"], us_per_sample=1e6 * (r["wall_s"] - start_wall) / (1000 * r["duration_s"])))
    for r in by_nodes:
        figs.append(C.figure(f"replay {node_s:g} s x{r['nodes']} nodes: wall", "-", r["wall_s"], "s", None,
                             cpu_s=r["cpu_s"],
                             us_per_sample=1e6 * (r["wall_s"] - start_wall) / (1000 * node_s * r["nodes"])))
    doc = {"command": "python -m benchmarks.cost_growth" + (" --quick" if quick else ""), "runs": runs,
           "statistic": "least of the runs, every replay taken in turn within each run",
           "loadavg_at_start": load, "loadavg_at_end": C.loadavg(),
           "startup": {"wall_s": start_wall, "cpu_s": start_cpu, "note": "replay of a 1 s file"},
           "by_length": by_len, "by_nodes": by_nodes,
           "exponents": {"length_wall": k_len, "length_cpu": k_len_cpu, "nodes_wall": k_nodes,
                         "nodes_cpu": k_nodes_cpu},
           "figures": figs}
    return C.publish("cost_growth", "Cost growth (replay, least of runs in turn)", doc, quick)


if __name__ == "__main__":
    main()
