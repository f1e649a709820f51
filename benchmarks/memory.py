"""Benchmark 4: resident memory over a 1-hour replay and a 10-minute live run, Rerun included.

    python -m benchmarks.memory [--quick]

RSS of the twin process (``/proc/<pid>/statm``) sampled over time: ``hydrotwin replay --fast
--events --summary --rrd`` of the 1-hour .log (quick: 60 s), and ``hydrotwin serve --rrd
--events`` fed by a bench on loopback udp_multicast for 10 minutes (quick: 20 s). Growth =
median RSS of the last tenth of the samples after warm-up over that of the first tenth; warm-up
is the first 25 % of the replay (reading and decoding the file: its arrays live to the end) and
the first 20 % of the live run. Target: growth < 10 %.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from benchmarks import common as C
from benchmarks.live_latency import live_run
from benchmarks.replay_throughput import replay_cmd


def main(argv=None) -> dict:
    ap = C.argparser(__doc__.splitlines()[0])
    ap.add_argument("--replay-duration", type=float)
    ap.add_argument("--live-duration", type=float)
    a = ap.parse_args(argv)
    quick = a.quick
    rdur = a.replay_duration or (60.0 if quick else 3600.0)
    ldur = a.live_duration or (20.0 if quick else 600.0)
    log = C.bench_log(rdur)
    load_r = C.loadavg()
    with tempfile.TemporaryDirectory(prefix="ht-mem-") as tmp:
        # Quick replay lasts a few seconds: sample often enough that a fast machine still gives
        # the 10 samples growth() needs.
        r = C.run(replay_cmd(log, Path(tmp)), every_s=0.1 if quick else 0.5)
        rrd_mb = (Path(tmp) / "replay.rrd").stat().st_size / 2**20
    rg = C.growth(r.rss_mb, 0.25)
    live = live_run(ldur, 1.0, rss_every_s=1.0 if quick else 2.0, rrd=True)
    lg = live["serve_rss"]
    figs = [
        C.figure(f"replay {rdur:g} s (+rrd): RSS growth after warm-up", "< 10 %", 100 * rg["growth"], "%",
                 rg["growth"] < 0.10, peak_mb=rg.get("peak_mb"), end_mb=rg.get("end_mb"), loadavg=load_r),
        C.figure(f"live {ldur:g} s (+rrd): RSS growth after warm-up", "< 10 %", 100 * lg["growth"], "%",
                 lg["growth"] < 0.10, peak_mb=lg.get("peak_mb"), end_mb=lg.get("end_mb"),
                 loadavg=live["loadavg"]),
    ]
    doc = {"command": "python -m benchmarks.memory" + (" --quick" if quick else ""),
           "replay": {"cmd": " ".join(r.cmd), "wall_s": r.wall_s, "rrd_mb": round(rrd_mb, 1), **rg,
                      "rss_series": [(round(t, 1), round(m, 1)) for t, m in r.rss_mb]},
           "live": {"cmd": live["serve_cmd"], "bench_cmd": live["bench_cmd"], **lg,
                    "dropped": live["dropped"], "rss_series": live["rss_series"]},
           "figures": figs}
    return C.publish("memory", "Memory (RSS of the twin process)", doc, quick)


if __name__ == "__main__":
    main()
