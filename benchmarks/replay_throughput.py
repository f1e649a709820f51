"""Benchmark 1: replay throughput of a 1-hour, 1 kHz, one-actuator candump .log.

    python -m benchmarks.replay_throughput [--quick]

Measured side by side in one run, medians of ``--runs`` (default 3; quick: 1 on a 60 s file):

- ``hydrotwin replay FILE --fast --events --summary --rrd`` (the full product path, Rerun on);
- reference A, the read floor: the same file iterated with python-can's ``can.LogReader`` alone;
- reference B, the naive twin (``benchmarks/reference_naive.py``): cantools per frame + filterpy UKF
  per 1 kHz sample, timed on a slice (60 s; quick 20 s) and extrapolated linearly to the file;
  both graded on the bench truth of that slice (median |error| of eta_v, eta_m, payload).
"""

from __future__ import annotations

import math
import tempfile
import time
from pathlib import Path

from benchmarks import common as C
from benchmarks import reference_naive as N


def replay_cmd(log: Path, out: Path, rrd: bool = True) -> list[str]:
    cmd = C.HYDROTWIN + ["replay", str(log), "--fast", "--events", str(out / "events.jsonl"),
                         "--summary", str(out / "summary.json"), "--quiet", "--overwrite"]
    return cmd + (["--rrd", str(out / "replay.rrd")] if rrd else [])


def least_in_turn(logs: list[Path], runs: int, out: Path) -> list[tuple[float, float]]:
    """(wall, CPU) of each log's replay (no ``--rrd``), the least of ``runs``, the logs taken in
    turn within each run: another job's interference only ever adds, and on this shared machine
    the same replay's CPU varies by up to 40 % from one minute to the next (in turn, a slow spell
    hits every log alike instead of one)."""
    best = [(math.inf, math.inf)] * len(logs)
    for _ in range(runs):
        for i, log in enumerate(logs):
            r = C.run(replay_cmd(log, out, rrd=False), every_s=1.0)
            best[i] = (min(best[i][0], r.wall_s), min(best[i][1], r.cpu_s))
    return best


def read_floor_cmd(log: Path) -> list[str]:
    return [C.PY, "-c", "import can,sys\nn=0\nfor m in can.LogReader(sys.argv[1]): n+=1\nprint(n)",
            str(log)]


def agreement(twin: dict, naive: dict, settle_s: float) -> dict:
    """Median |twin - naive| of the estimates at the twin's block times after ``settle_s``."""
    import numpy as np

    t = twin["t"]
    ok = t > settle_s
    out = {}
    for k in ("eta_v", "eta_m", "payload_kg"):
        nv = np.interp(t[ok], naive["t"], naive[k])
        out[k] = float(np.median(np.abs(twin[k][ok] - nv))) if ok.any() else None
    return out


def main(argv=None) -> dict:
    ap = C.argparser(__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int)
    ap.add_argument("--duration", type=float, help="recording length, s (default 3600; quick 60)")
    ap.add_argument("--slice", type=float, help="reference B slice, s (default 60; quick 5)")
    a = ap.parse_args(argv)
    quick = a.quick
    dur = a.duration or (60.0 if quick else 3600.0)
    runs = a.runs or (1 if quick else 3)
    # quick: 20 s, the shortest slice in which the twin's eta_v has converged (it separates the
    # flow-meter gain from pump leakage at the first idle phase, ~15 s in)
    sl = a.slice or (20.0 if quick else 60.0)
    log = C.bench_log(dur)
    size_mb = log.stat().st_size / 2**20
    with open(log, "rb") as f:
        frames = sum(1 for _ in f)
    fast, floor, loads = [], [], []
    rss_growth = None
    with tempfile.TemporaryDirectory(prefix="ht-replay-") as tmp:
        out = Path(tmp)
        for i in range(runs):
            loads.append(C.loadavg())
            r = C.run(replay_cmd(log, out), every_s=0.5)
            fast.append((r.wall_s, r.cpu_s))
            if i == 0:
                rss_growth = C.growth(r.rss_mb, 0.25)
                rrd_mb = (out / "replay.rrd").stat().st_size / 2**20
                import json
                summ = json.loads((out / "summary.json").read_text())
            r = C.run(read_floor_cmd(log), every_s=1.0)
            floor.append((r.wall_s, r.cpu_s))
            assert int(r.stdout.split()[-1]) == frames, "LogReader frame count differs"
    # reference B and the twin on the same slice (own file, with the truth)
    slog = C.bench_log(sl, truth=True)
    loads.append(C.loadavg())
    t0 = time.process_time()
    naive = N.naive_run(slog, sl)
    naive_cpu = time.process_time() - t0
    t0 = time.process_time()
    twin = N.fast_run(slog)
    twin_cpu = time.process_time() - t0
    truth = C.truth_path(slog)
    settle = min(20.0, 0.6 * sl)
    g_naive, g_twin = N.grade(naive, truth, settle), N.grade(twin, truth, settle)

    agree = agreement(twin, naive, settle)
    wall = C.median(w for w, _ in fast)
    cpu = C.median(c for _, c in fast)
    fl_wall = C.median(w for w, _ in floor)
    b_wall = naive["wall_s"] * dur / naive["sim_s"]
    b_cpu = naive_cpu * dur / naive["sim_s"]
    scale = dur / 3600.0
    figs = [
        C.figure("replay 1 h: wall time", f"<= {72 * scale:g} s", wall, "s", wall <= 72 * scale,
                 cpu_s=cpu),
        C.figure("replay: x real time", ">= 50", dur / wall, "x", dur / wall >= 50),
        C.figure("replay vs read floor A (LogReader)", "<= 2x A", wall, "s", wall <= 2 * fl_wall,
                 reference=fl_wall, ratio=wall / fl_wall),
        C.figure("naive B (extrapolated) / replay", ">= 10x", wall, "s", b_wall / wall >= 10,
                 reference=b_wall, ratio=b_wall / wall, note=f"B timed on {sl:g} s, x{dur / sl:g}"),
        C.figure("naive B CPU / replay CPU", ">= 10x", cpu, "s", b_cpu / cpu >= 10,
                 reference=b_cpu, ratio=b_cpu / cpu),
    ]
    if quick:  # a 60 s file is all start-up: the timing targets are for the hour
        for f in figs:
            f["pass"] = None
    for k, unit in (("eta_v", "abs"), ("eta_m", "abs"), ("payload_rel", "rel")):
        figs.append(C.figure(f"error {k}: twin vs naive B ({sl:g} s)", "twin <= B", g_twin[k], unit,
                             g_twin[k] <= g_naive[k], reference=g_naive[k],
                             ratio=g_twin[k] / g_naive[k] if g_naive[k] else None))
    doc = {
        "command": "python -m benchmarks.replay_throughput" + (" --quick" if quick else ""),
        "recording": {"path": str(log), "duration_s": dur, "frames": frames, "size_mb": round(size_mb, 1),
                      "made_by": (log.with_suffix(".done")).read_text().strip()},
        "replay_cmd": " ".join(replay_cmd(log, Path("OUT"))),
        "read_floor_cmd": " ".join(read_floor_cmd(log)),
        "runs": runs, "replay_wall_s": [w for w, _ in fast], "replay_cpu_s": [c for _, c in fast],
        "read_floor_wall_s": [w for w, _ in floor], "read_floor_cpu_s": [c for _, c in floor],
        "replay_rss": rss_growth, "rrd_mb": round(rrd_mb, 1),
        "replay_summary": {k: summ.get(k) for k in ("frames", "samples", "rejected", "sim_time_s")},
        "naive_slice": {"slice_s": sl, "wall_s": naive["wall_s"], "cpu_s": naive_cpu,
                        "frames": naive["frames"], "samples": naive["samples"],
                        "extrapolated_wall_s": b_wall, "extrapolated_cpu_s": b_cpu, "errors": g_naive},
        "twin_slice": {"slice_s": sl, "wall_s": twin["wall_s"], "cpu_s": twin_cpu, "errors": g_twin},
        "twin_vs_naive": agree,
        "loadavg_per_run": loads,
        "figures": figs,
    }
    return C.publish("replay_throughput",
                     f"Replay throughput ({dur:g} s recording, {frames} frames, median of {runs})", doc, quick)


if __name__ == "__main__":
    main()
