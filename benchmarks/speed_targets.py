"""Benchmark: replay cost against python-can's read of the same file, per actuator.

    python -m benchmarks.speed_targets [--quick] [--runs N] [--minutes M]

Measured side by side in one run (medians of ``--runs``, default 3; quick: 1 run, 1 min; within
each run the replay and the read of target 1's file, then of target 2's, so that a spell of the
shared host falls on both):

- target 1: ``hydrotwin replay`` of one actuator, M min (default 10) at 1 kHz, with events,
  summary and ``.rrd``, against reference A = ``can.LogReader`` iterating the same file
  (target <= 0.4x A, wall and CPU);
- target 2: a 10-actuator ``.log`` (1 min each, interleaved by time) the same way against its
  own read (<= 0.4x), and its CPU per frame against target 1's (<= 1x: batching must not
  cost per actuator);
- target 5: RSS growth after warm-up of the target-1 replay (flat: < 10 %), and the CPU
  exponent against recording length: the cost of the minutes after the first in replays of
  1, M/2 and M min (the 1 min replay taken off, so that start-up and what happens once, the
  imports and the filter's opening period, cancel): linear means 1, a cost growing with the
  length more than 1 (target: at most 1.1);
- the Zenoh telemetry decode per 20-sample message (``TelemetryDecoder.decode_columns``) and
  its JSON parse alone with the standard library, orjson and msgspec where installed.

Every replay runs as its own process (``python -m hydrotwin replay ...``): start-up is in the
figures, as a user sees it. On a shared machine read the CPU ratios: the load average is in
every figure.
"""

from __future__ import annotations

import json
import math
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from benchmarks import common as C
from benchmarks.replay_throughput import least_in_turn, replay_cmd
from benchmarks.replay_throughput import read_floor_cmd as read_cmd


def side_by_side(logs: list[Path], runs: int, out: Path) -> list[dict]:
    """Replay and read of each file, alternated, the files taken in turn within each run (so
    that a spell of the shared host falls on every file alike, and the ratios between files
    hold too); per file the medians of wall and CPU, and the first run's RSS."""
    acc = [{"rep": [], "rd": [], "loads": [], "rss": None} for _ in logs]
    for _ in range(runs):
        for k, (log, a) in enumerate(zip(logs, acc)):
            d = out / f"log{k}"
            d.mkdir(exist_ok=True)
            a["loads"].append(C.loadavg())
            r = C.run(replay_cmd(log, d), every_s=0.25)
            a["rep"].append((r.wall_s, r.cpu_s))
            if a["rss"] is None:
                # warm-up: start-up and the first 4 MB block of text are the first ~1.6 s of a ~5 s replay
                a["rss"] = C.growth(r.rss_mb, 0.4)
            r = C.run(read_cmd(log), every_s=1.0)
            a["rd"].append((r.wall_s, r.cpu_s))
            a["frames"] = int(r.stdout.split()[-1])
    out_rows = []
    for k, a in enumerate(acc):
        summary = json.loads((out / f"log{k}" / "summary.json").read_text())
        rep, rd = a["rep"], a["rd"]
        out_rows.append({"replay_wall_s": C.median(w for w, _ in rep), "replay_cpu_s": C.median(c for _, c in rep),
                         "read_wall_s": C.median(w for w, _ in rd), "read_cpu_s": C.median(c for _, c in rd),
                         "frames": a["frames"], "runs": runs, "loadavg": a["loads"], "rss": a["rss"],
                         "all_replay": rep, "all_read": rd, "samples": summary["samples"],
                         "actuators": len(summary["actuators"])})
    return out_rows


def zenoh_decode(n_msgs: int = 2000) -> dict:
    """Per-message cost of the telemetry decode and of the JSON parse inside it."""
    from benchmarks.fleet import load_payloads, template
    from hydrotwin.adapters.zenoh.telemetry import TelemetryDecoder

    payloads = load_payloads(template(10.0))[:n_msgs]
    columns = load_payloads(template(10.0, "columns"))[:n_msgs]
    binary = load_payloads(template(10.0, "binary"))[:n_msgs]
    key = "hydraulics/site-a/template/telemetry"
    dec = TelemetryDecoder()

    def per_msg(fn, msgs=payloads) -> float:
        best = math.inf
        for _ in range(3):
            t0 = time.perf_counter()
            for p in msgs:
                fn(p)
            best = min(best, (time.perf_counter() - t0) / len(msgs))
        return best * 1e6

    out = {"samples_per_message": len(json.loads(payloads[0])),
           "decode_columns_us": per_msg(lambda p: dec.decode_columns(key, p)),
           "decode_column_batch_us": per_msg(lambda p: dec.decode_columns(key, p), columns),
           "decode_binary_us": per_msg(lambda p: dec.decode_columns(key, p), binary),
           # a live worker's drain: one message of each of 100 actuators, decoded together
           "decode_binary_drain_us": per_msg(
               lambda d: dec.decode_columns_many(d),
               [[(f"hydraulics/site-a/a{j:03d}/telemetry", p) for j in range(100)] for p in binary[:200]]) / 100,
           "bytes_per_message": {"rows": sum(map(len, payloads)) / len(payloads),
                                 "columns": sum(map(len, columns)) / len(columns),
                                 "binary": sum(map(len, binary)) / len(binary)},
           "json_loads_us": per_msg(lambda p: json.loads(p.decode()))}
    try:
        import orjson
        out["orjson_loads_us"] = per_msg(orjson.loads)
    except ImportError:
        pass
    try:
        import msgspec
        d = msgspec.json.Decoder()
        out["msgspec_decode_us"] = per_msg(d.decode)
    except ImportError:
        pass
    return out


@dataclass(frozen=True)
class TargetRuns:
    """Targets 1 and 2's recordings and run count, from a benchmark's command line."""

    quick: bool
    runs: int
    minutes: float  # target 1: one actuator this long
    per_node_s: float  # target 2: ten actuators this long each, interleaved
    one_log: Path
    ten_log: Path


def target_runs(argv, description: str) -> TargetRuns:
    """``[--quick] [--runs N] [--minutes M]``: 3 runs of 10 min (quick: 1 of 1 min) and the
    10-actuator log of 60 s each (quick: 10 s), the recordings made (cached) if need be."""
    ap = C.argparser(description)
    ap.add_argument("--runs", type=int)
    ap.add_argument("--minutes", type=float)
    a = ap.parse_args(argv)
    minutes = a.minutes or (1.0 if a.quick else 10.0)
    per_node_s = 10.0 if a.quick else 60.0
    return TargetRuns(a.quick, a.runs or (1 if a.quick else 3), minutes, per_node_s,
                      C.bench_log(60.0 * minutes), C.merged_log(per_node_s, 10))


def main(argv=None) -> dict:
    tr = target_runs(argv, __doc__.splitlines()[0])
    quick, runs, minutes, per_node_s = tr.quick, tr.runs, tr.minutes, tr.per_node_s
    one_log, ten_log = tr.one_log, tr.ten_log
    with tempfile.TemporaryDirectory(prefix="ht-speed-") as tmp:
        out = Path(tmp)
        t1, t2 = side_by_side([one_log, ten_log], runs, out)
        half = minutes / 2
        if half > 1:
            start, short, long_ = (c for _, c in least_in_turn(
                [C.bench_log(60.0), C.bench_log(60.0 * half), one_log], runs, out))
        else:
            start = short = long_ = math.nan
    zd = zenoh_decode()
    r1w, r1c = t1["replay_wall_s"] / t1["read_wall_s"], t1["replay_cpu_s"] / t1["read_cpu_s"]
    r2w, r2c = t2["replay_wall_s"] / t2["read_wall_s"], t2["replay_cpu_s"] / t2["read_cpu_s"]
    pf1 = t1["replay_cpu_s"] / t1["frames"] * 1e6
    pf2 = t2["replay_cpu_s"] / t2["frames"] * 1e6
    k = (math.log((long_ - start) / (short - start)) / math.log((minutes - 1) / (half - 1))
         if half > 1 and long_ > start and short > start else math.nan)
    figs = [
        C.figure(f"T1 replay 1 actuator {minutes:g} min (events, summary, rrd) / read, wall",
                 "<= 0.4x", t1["replay_wall_s"], "s", r1w <= 0.4, reference=t1["read_wall_s"],
                 ratio=r1w),
        C.figure("T1 ... same, CPU", "<= 0.4x", t1["replay_cpu_s"], "s", r1c <= 0.4,
                 reference=t1["read_cpu_s"], ratio=r1c),
        C.figure(f"T1 x real time (wall)", "~300x", 60.0 * minutes / t1["replay_wall_s"], "x", None),
        C.figure(f"T2 replay 10 actuators x {per_node_s:g} s / read, wall", "<= 0.4x",
                 t2["replay_wall_s"], "s", r2w <= 0.4, reference=t2["read_wall_s"], ratio=r2w),
        C.figure("T2 ... same, CPU", "<= 0.4x", t2["replay_cpu_s"], "s", r2c <= 0.4,
                 reference=t2["read_cpu_s"], ratio=r2c),
        C.figure("T2 CPU per frame vs T1's", "<= 1x", pf2, "us", pf2 <= pf1, reference=pf1,
                 ratio=pf2 / pf1),
        C.figure("T5 replay RSS growth after warm-up (T1)", "< 10 %",
                 100 * (t1["rss"].get("growth") or math.nan), "%",
                 (t1["rss"].get("growth") or math.inf) < 0.10, peak_mb=t1["rss"].get("peak_mb")),
        # below 1: the later minutes cost less than the earlier (what is paid once, spread out);
        # a cost growing with length would show above 1
        C.figure(f"T5 CPU exponent in length (1, {half:g} and {minutes:g} min)", "<= 1.1", k, "",
                 k <= 1.1 if math.isfinite(k) else None, one_min_cpu_s=start,
                 half_cpu_s=short, long_cpu_s=long_),
        C.figure("Zenoh decode per 20-sample message: array of objects", "-", zd["decode_columns_us"],
                 "us", None),
        C.figure("... the same samples as one object of arrays", "-", zd["decode_column_batch_us"],
                 "us", None, reference=zd["decode_columns_us"],
                 ratio=zd["decode_column_batch_us"] / zd["decode_columns_us"]),
        C.figure("... the same samples as a binary batch", "-", zd["decode_binary_us"],
                 "us", None, reference=zd["decode_column_batch_us"],
                 ratio=zd["decode_binary_us"] / zd["decode_column_batch_us"]),
        C.figure("... binary, a drain of 100 actuators' messages at once", "-",
                 zd["decode_binary_drain_us"], "us", None, reference=zd["decode_binary_us"],
                 ratio=zd["decode_binary_drain_us"] / zd["decode_binary_us"]),
        C.figure("... its JSON parse: stdlib json.loads", "-", zd["json_loads_us"], "us", None),
    ]
    if "orjson_loads_us" in zd:
        figs.append(C.figure("... orjson.loads", "-", zd["orjson_loads_us"], "us", None,
                             reference=zd["json_loads_us"],
                             ratio=zd["orjson_loads_us"] / zd["json_loads_us"]))
    if "msgspec_decode_us" in zd:
        figs.append(C.figure("... msgspec.json.decode", "-", zd["msgspec_decode_us"], "us", None,
                             reference=zd["json_loads_us"],
                             ratio=zd["msgspec_decode_us"] / zd["json_loads_us"]))
    if quick:
        for f in figs:
            f["pass"] = None  # a minute is mostly start-up: the targets are for 10 min
    doc = {"command": "python -m benchmarks.speed_targets" + (" --quick" if quick else ""),
           "one_actuator": {"log": str(one_log), **t1}, "ten_actuators": {"log": str(ten_log), **t2},
           "replay_cmd": " ".join(replay_cmd(one_log, Path("OUT"))),
           "read_cmd": " ".join(read_cmd(one_log)), "zenoh_decode": zd, "figures": figs}
    return C.publish("speed_targets",
                     "Speed targets (replay against python-can's LogReader read)", doc, quick)


if __name__ == "__main__":
    main()
