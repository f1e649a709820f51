"""``hydrotwin replay``: a recording through the same pipeline as a live run; many recordings
(paths, directories, globs) in parallel on local processes or a Dask cluster, with one
summary table (``hydrotwin.adapters.runtime.archive``)."""

from __future__ import annotations

import sys

import glob
from pathlib import Path

from hydrotwin.adapters.errors import DamagedInput, UserError
from hydrotwin.adapters.recording_base import damage_summary
from hydrotwin.adapters.runtime import heap
from hydrotwin.adapters.runtime.pipeline import add_speed_arguments, speed_of
from hydrotwin.adapters.cli.twin_options import add_twin_arguments

SETTLES_HEAP = True  # a single recording's start-up is frozen once built (runtime.heap)
HELP = ("Run a recording (.log, .asc, .blf, .mf4, .jsonl) through the twin; many recordings "
        "(files, directories, globs) in parallel on Dask with one summary table.")


def add_arguments(p) -> None:
    p.add_argument("file", metavar="RECORDING", nargs="+",
                   help="recording to replay; several files, directories or globs make an "
                        "archive run (per-file events and summary in --out, one table)")
    add_speed_arguments(p, "times the original timing (default 1)")
    add_twin_arguments(p)
    p.add_argument("--progress", action="store_true", default=None,
                   help="show the progress bar even when stderr is not a terminal")
    p.add_argument("--quiet", action="store_true", help="no result table")
    arch = p.add_argument_group("archives (many recordings)")
    arch.add_argument("--workers", type=int, metavar="N",
                      help="replay on a Dask LocalCluster of N processes on loopback "
                           "(with --dask: ignored, the cluster has its own)")
    arch.add_argument("--dask", metavar="tcp://HOST:8786",
                      help="replay on an existing Dask distributed cluster (recordings and --out "
                           "must be on a file system its workers share)")
    arch.add_argument("--out", metavar="DIR",
                      help="archive run: per-file <name>.events.jsonl and <name>.summary.json "
                           "here (default replay-archive/); the table goes to --summary "
                           "(default DIR/archive-summary.json)")
    arch.add_argument("--diff", metavar="OLD_SUMMARY",
                      help="list the verdicts that changed against an earlier archive table")


def is_archive(args) -> bool:
    specs = args.file
    return (len(specs) > 1 or args.workers is not None or args.dask is not None
            or args.out is not None or args.diff is not None
            or any(Path(s).is_dir() or glob.has_magic(s) for s in specs))


def run(args) -> int:
    speed = speed_of(args)
    if is_archive(args):
        heap.release()  # many jobs in this process: never frozen (hydrotwin.adapters.runtime.heap)
        return run_archive(args)
    from hydrotwin.adapters.runtime.archive import replay_file
    from hydrotwin.adapters.cli.twin_options import check_twin_args

    check_twin_args(args)  # --node range, outputs refused unless --overwrite
    path = args.file[0]
    summary, damage = replay_file(path, config=args.config, baseline=args.baseline,
                                  nodes=args.node, events=args.events, rrd=args.rrd,
                                  summary=args.summary, save_baseline=args.save_baseline,
                                  speed=speed, progress=args.progress,
                                  overwrite=bool(getattr(args, "overwrite", False)),
                                  kernels=args.kernels, ready=heap.settle)
    if not args.quiet:
        print_result(summary)
        if args.rrd:  # as demo does
            print(f"\nopen the dashboard:  rerun {args.rrd}\n  in a browser (loopback only):  rerun "
                  f"--serve-web --bind 127.0.0.1 --web-viewer-port 9090 {args.rrd}   then open "
                  "http://127.0.0.1:9090")
    if damage:
        raise DamagedInput(f"{path}: damaged: {damage_summary(damage)} (the rest was processed)")
    return 0


def run_archive(args) -> int:
    """Many recordings, each replayed as fast as possible as if alone; one table."""
    from hydrotwin.adapters.cli.twin_options import read_baseline, twin_config
    from hydrotwin.adapters.runtime import archive as ar
    from hydrotwin.adapters.runtime.pipeline import write_json

    for opt, name in ((args.events, "--events"), (args.rrd, "--rrd"),
                      (args.save_baseline, "--save-baseline")):
        if opt:
            raise UserError(f"{name} names one file; an archive run writes per-file events and "
                            f"summaries into --out DIR")
    if args.workers is not None and args.workers < 1:
        raise UserError(f"--workers must be at least 1, got {args.workers}")
    twin_config(args)  # a bad config, kernels or baseline is one error here, not one per file
    read_baseline(args.baseline)
    old = ar.read_table(args.diff) if args.diff else None
    paths = ar.expand_recordings(args.file)
    out_dir = Path(args.out or "replay-archive")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"{out_dir}: cannot create the output directory: {exc.strerror}") from None
    jobs = ar.make_jobs(paths, out_dir, args.config, args.baseline, args.node,
                        overwrite=bool(getattr(args, "overwrite", False)), kernels=args.kernels)
    table_path = args.summary or str(out_dir / "archive-summary.json")

    def done(e):
        if args.progress:
            print(f"{e['recording']}: {e['status']}", file=sys.stderr, flush=True)

    run = ar.run_archive(jobs, workers=args.workers, scheduler=args.dask, on_done=done)
    doc = ar.table(run)
    if old is not None:
        doc["diff_against"] = args.diff
        doc["changed"] = ar.diff_tables(old, doc)
    write_json(table_path, doc)
    if not args.quiet:
        ar.print_table(doc)
        print(f"table: {table_path}; per-file events and summaries in {out_dir}/")
    if old is not None:
        ar.print_diff(doc["changed"], args.diff)
    bad = [e for e in run.entries if e["status"] != "ok"]
    if bad:
        raise DamagedInput(f"{len(bad)} of {len(run.entries)} recordings not ok "
                           f"(first: {bad[0]['recording']}: {bad[0]['status']}: {bad[0]['message']}); "
                           f"the rest were processed")
    return 0


def print_result(summary: dict, out=None) -> None:
    """A short table of what the twin found (on ``out``, default the current sys.stdout)."""
    out = out or sys.stdout
    print(f"{summary['frames']} frames, {summary['samples']} samples, "
          f"{summary['sim_time_s']:.1f} s of data in {summary['wall_s']:.1f} s", file=out)
    if summary["rejected"]:
        rej = ", ".join(f"{k} {v}" for k, v in summary["rejected"].items())
        print(f"rejected: {rej}", file=out)
    if not summary["actuators"]:  # no empty table: say what happened instead
        print("no actuator seen: nothing in the input decoded as telemetry", file=out)
        return
    head = f"{'actuator':<14} {'C_t40 m3/(s Pa)':>16} {'x baseline':>10} {'payload kg':>10} " \
           f"{'eta_v':>6} {'eta_m':>6} {'eta_o':>6}  alarms; warnings"
    print(head, file=out)
    for name, a in summary["actuators"].items():
        base = a.get("baseline_leak_coeff_40c")
        ct = a.get("leak_coeff_40c")
        ratio = f"{ct / base:.1f}" if ct and base else "-"
        # counted apart: "leakage 1" under alarms is one alarm, warnings are their own list
        alarms = ", ".join(f"{k} {v}" for k, v in a.get("alarms", {}).items()) or "none"
        warnings = ", ".join(f"{k} {v}" for k, v in a.get("warnings", {}).items()) or "none"

        def g(k, fmt):
            v = a.get(k)  # null in the summary: not observable here, so "unknown", never a number
            return format(v, fmt) if v is not None else format("unknown", fmt.split(".")[0])
        print(f"{name:<14} {g('leak_coeff_40c', '>16.3e')} {ratio:>10} {g('payload_kg', '>10.1f')} "
              f"{g('eta_v', '>6.3f')} {g('eta_m', '>6.3f')} {g('eta_o', '>6.3f')}  {alarms}; {warnings}",
              file=out)
    print_raised(summary, out)
    for name, a in summary["actuators"].items():
        c = a.get("cycles")
        if c:
            bands = (f"lost-flow bands {c['lost_flow_warning_lpm']:g}/{c['lost_flow_alarm_lpm']:g} L/min"
                     if c.get("lost_flow_warning_lpm") or c.get("lost_flow_alarm_lpm")
                     else f"band {100 * c['eff_tol']:.2f} %-points")
            print(f"{name}: cycle verdicts: {c['passed']} passed, {c['warning']} warning, "
                  f"{c['alarm']} alarm, {c['undetermined']} undetermined ({bands})", file=out)


def print_raised(summary: dict, out=None, limit: int = 12) -> None:
    """Each raised alarm and warning (alarms first) with its time since the start of the data and
    in UTC; events.jsonl keeps the epoch ``t``."""
    from hydrotwin.adapters.runtime.event_log import when

    out = out or sys.stdout
    t0 = summary.get("t_start")
    t0 = float("nan") if t0 is None else t0
    for name, a in summary["actuators"].items():
        raised = sorted(a.get("raised", []), key=lambda r: (r["severity"] != "alarm", r["t"]))
        for r in raised[:limit]:
            what = r["kind"] + (f" ({r['sensor']})" if r.get("sensor") else "")
            print(f"  {name}: {r['severity']} {what} at {when(r['t'], t0)}", file=out)
        if len(raised) > limit:
            print(f"  {name}: {len(raised) - limit} more raised (see the events file)", file=out)
