"""Benchmark: an archive re-judged on a Dask LocalCluster, two workers against one.

    python -m benchmarks.archive_replay [--quick] [--files N] [--seconds S]

Replays N bench recordings (nominal, nodes 1..N, seeds 1..N, S s each at 1 kHz; full: 8 x 120 s,
quick: 4 x 20 s) through ``hydrotwin.adapters.runtime.archive.run_archive`` -- the code behind
``hydrotwin replay DIR --workers W`` -- here one after the other, on a LocalCluster of 1 worker
and of 2 workers (loopback, dashboard off). The figure is the speed-up of 2 workers over 1 on
the jobs' wall time (from the first submission to the last result; the cluster's start-up,
about 2 s, is reported apart), target >= 1.8x. Also checks the per-file events are the same on
every engine.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from benchmarks import common as C


def run_engine(paths, out: Path, workers: int | None) -> tuple[dict, dict]:
    from hydrotwin.adapters.runtime import archive as ar

    out.mkdir(parents=True, exist_ok=True)
    jobs = ar.make_jobs(paths, out, overwrite=True)
    load = C.loadavg()
    t0 = time.perf_counter()
    run = ar.run_archive(jobs, workers=workers)
    wall = time.perf_counter() - t0
    events = {Path(e["events"]).name: Path(e["events"]).read_text() for e in run.entries}
    bad = [e for e in run.entries if e["status"] != "ok"]
    if bad:
        raise RuntimeError(f"{bad[0]['recording']}: {bad[0]['status']}: {bad[0]['message']}")
    return {"engine": run.engine, "workers": run.workers, "wall_s": round(wall, 3),
            "jobs_wall_s": round(run.jobs_wall_s, 3), "startup_s": run.extra.get("startup_s"),
            "per_file_s": [e["wall_s"] for e in run.entries],
            "cpu_s": round(sum(e["cpu_s"] for e in run.entries), 3), "loadavg": load}, events


def main(argv=None) -> dict:
    ap = C.argparser(__doc__.splitlines()[0])
    ap.add_argument("--files", type=int)
    ap.add_argument("--seconds", type=float)
    a = ap.parse_args(argv)
    n = a.files or (4 if a.quick else 8)
    secs = a.seconds or (20.0 if a.quick else 120.0)
    paths = [C.bench_log(secs, node=i, seed=i) for i in range(1, n + 1)]
    with tempfile.TemporaryDirectory(prefix="ht-archive-") as tmp:
        serial, ev0 = run_engine(paths, Path(tmp) / "serial", None)
        one, ev1 = run_engine(paths, Path(tmp) / "w1", 1)
        two, ev2 = run_engine(paths, Path(tmp) / "w2", 2)
    same = ev0 == ev1 == ev2
    speedup = one["jobs_wall_s"] / two["jobs_wall_s"]
    frames_s = n * secs
    figures = [
        C.figure(f"archive {n} x {secs:g} s: 2 workers vs 1 (jobs wall)", ">= 1.8x",
                 two["jobs_wall_s"], "s", speedup >= 1.8, reference=one["jobs_wall_s"],
                 ratio=speedup),
        C.figure("archive: 1 worker vs in-process serial", "-", one["jobs_wall_s"], "s", None,
                 reference=serial["jobs_wall_s"], ratio=serial["jobs_wall_s"] / one["jobs_wall_s"]),
        C.figure("archive: 2 workers, data s per wall s", "-", frames_s / two["jobs_wall_s"], "x", None),
        C.figure("archive: jobs' CPU, 2 workers vs 1 (no per-job cost of parallelism)", "~1x",
                 two["cpu_s"], "s", None, reference=one["cpu_s"], ratio=two["cpu_s"] / one["cpu_s"]),
        C.figure("archive: LocalCluster start-up (2 workers)", "-", two["startup_s"], "s", None),
        C.figure("archive: same events on every engine", "identical", float(same), "bool", same),
    ]
    C.print_table("Archive replay on a Dask LocalCluster", figures)
    doc = {"command": "python -m benchmarks.archive_replay" + (" --quick" if a.quick else ""),
           "files": n, "seconds_each": secs, "runs": {"serial": serial, "1 worker": one,
                                                        "2 workers": two},
           "figures": figures}
    print(f"wrote {C.write_result('archive_replay', doc, a.quick)}")
    return doc


if __name__ == "__main__":
    main()
