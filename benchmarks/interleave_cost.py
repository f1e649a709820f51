"""Benchmark: what interleaving many actuators in one recording costs a replay, imports apart.

    python -m benchmarks.interleave_cost [--quick] [--runs N] [--nodes K] [--seconds S]

Speed target 2 asks a 10-actuator ``.log`` (1 min each, interleaved) to cost no more CPU a frame
than one actuator's 10 minutes (target 1). Both replays pay the same start-up (imports, the
kernels), so what differs is the pipeline's. This runs ``hydrotwin replay`` (events, summary and
``.rrd``) in this one process, after a warm-up replay that pays the imports, on:

- ``merged``: K nodes' logs of S s each, merged by time into one file (target 2's file for
  K = 10, S = 60);
- ``separate``: the same K logs, replayed one after the other (the same frames, not
  interleaved; each replay sets up its own twin and sinks);
- ``one``: one actuator's log of K x S s (target 1's file for K = 10, S = 60).

Each is the least CPU of ``--runs`` (default 3, in turn). ``merged`` against ``separate`` is what
the interleave itself costs; ``merged`` against ``one``, a frame each, is target 2's ratio
without the start-up. Quick: 3 nodes of 10 s, one run.
"""

from __future__ import annotations

import gc
import json
import tempfile
import time
from pathlib import Path

from benchmarks import common as C
from benchmarks.replay_throughput import replay_cmd


def replay(log: Path, out: Path) -> tuple[float, int]:
    """CPU and frames of one in-process ``hydrotwin replay`` of ``log`` (events, summary and
    ``.rrd``: the speed targets' command)."""
    from hydrotwin.adapters.cli.main import main

    gc.collect()
    t0 = time.process_time()
    rc = main(replay_cmd(log, out)[len(C.HYDROTWIN):])
    cpu = time.process_time() - t0
    if rc != 0:
        raise RuntimeError(f"hydrotwin replay {log} exited {rc}")
    return cpu, json.loads((out / "summary.json").read_text())["frames"]


def main(argv=None) -> dict:
    ap = C.argparser(__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int)
    ap.add_argument("--nodes", type=int)
    ap.add_argument("--seconds", type=float)
    a = ap.parse_args(argv)
    k = a.nodes or (3 if a.quick else 10)
    s = a.seconds or (10.0 if a.quick else 60.0)
    runs = a.runs or (1 if a.quick else 3)
    merged = C.merged_log(s, k)
    separate = [C.bench_log(s, node=n, seed=n) for n in range(1, k + 1)]
    one = C.bench_log(k * s)
    cases = {"merged": [merged], "separate": separate, "one": [one]}
    best = dict.fromkeys(cases, float("inf"))
    n_frames: dict[str, int] = {}
    loads = []
    with tempfile.TemporaryDirectory(prefix="ht-interleave-") as tmp:
        out = Path(tmp)
        replay(C.bench_log(2.0), out)  # the imports and the kernels' cache, paid once
        for _ in range(runs):
            loads.append(C.loadavg())
            for name, logs in cases.items():
                done = [replay(p, out) for p in logs]
                best[name] = min(best[name], sum(cpu for cpu, _ in done))
                n_frames[name] = sum(n for _, n in done)
    per_frame_us = {name: best[name] / n_frames[name] * 1e6 for name in cases}
    figs = [C.figure(f"{k} actuators x {s:g} s interleaved, CPU (imports apart)", "-",
                     best["merged"], "s", None, frames=n_frames["merged"]),
            C.figure("... the same logs one after the other", "-", best["separate"], "s", None,
                     frames=n_frames["separate"]),
            C.figure("... interleaved / one after the other", "~ 1x", best["merged"],
                     "s", None, reference=best["separate"],
                     ratio=best["merged"] / best["separate"]),
            C.figure(f"... a frame, against one actuator's {k * s:g} s", "<= 1x",
                     per_frame_us["merged"], "us", per_frame_us["merged"] <= per_frame_us["one"],
                     reference=per_frame_us["one"],
                     ratio=per_frame_us["merged"] / per_frame_us["one"])]
    doc = {"command": "python -m benchmarks.interleave_cost" + (" --quick" if a.quick else "")
           + (f" --runs {a.runs}" if a.runs else "") + (f" --nodes {a.nodes}" if a.nodes else "")
           + (f" --seconds {a.seconds:g}" if a.seconds else ""),
           "nodes": k, "seconds_per_node": s, "runs": runs, "cpu_s": best, "frames": n_frames,
           "cpu_us_per_frame": per_frame_us, "loadavg_per_run": loads, "figures": figs}
    return C.publish("interleave_cost", "What interleaving actuators costs a replay", doc, a.quick)


if __name__ == "__main__":
    main()
