"""``hydrotwin replay``: a recording through the same pipeline as a live run."""

from __future__ import annotations

import sys

from hydrotwin.adapters.errors import DamagedInput
from hydrotwin.adapters.runtime.pipeline import Pacer, Pipeline, Progress, write_json
from hydrotwin.adapters.recording_base import damage_summary
from hydrotwin.adapters.runtime.replay_source import ReplaySource
from hydrotwin.adapters.cli.twin_options import add_twin_arguments, build_file_sinks, build_twin, write_baseline

HELP = "Run a recording (.log, .asc, .blf, .mf4, .jsonl) through the twin."


def add_arguments(p) -> None:
    p.add_argument("file", metavar="FILE", help="recording to replay")
    speed = p.add_mutually_exclusive_group()
    speed.add_argument("--speed", type=float, default=1.0, metavar="X",
                       help="times the original timing (default 1)")
    speed.add_argument("--fast", action="store_true", help="as fast as possible")
    add_twin_arguments(p)
    p.add_argument("--progress", action="store_true", default=None,
                   help="show the progress bar even when stderr is not a terminal")
    p.add_argument("--quiet", action="store_true", help="no result table")


def run(args) -> int:
    if not args.fast and not args.speed > 0:
        from hydrotwin.adapters.errors import UserError
        raise UserError(f"--speed must be positive, got {args.speed}")
    twin = build_twin(args)
    src = ReplaySource(args.file, args.node)
    pipe = Pipeline(twin, build_file_sinks(args, twin, source=str(args.file)))
    pacer = Pacer(None if args.fast else args.speed)
    progress = None
    try:
        for t_rec, cols in src:
            if progress is None:
                progress = Progress(src.span_s, "replay", args.progress)
                t_start = t_rec
            pacer.wait(t_rec)
            pipe.push(cols)
            progress.update(t_rec - t_start)
    except KeyboardInterrupt:
        pass
    finally:
        pipe.finish()
        if progress is not None:
            progress.close()
    pipe.stats.damage = list(src.damage)
    summary = pipe.summary(src.rejects, src.frames)
    if args.summary:
        write_json(args.summary, summary)
    if args.save_baseline:
        write_baseline(args.save_baseline, twin)
    if not args.quiet:
        print_result(summary)
    if src.damage:
        raise DamagedInput(f"{args.file}: damaged: {damage_summary(src.damage)} (the rest was processed)")
    return 0


def print_result(summary: dict, out=sys.stdout) -> None:
    """A short table of what the twin found."""
    print(f"{summary['frames']} frames, {summary['samples']} samples, "
          f"{summary['sim_time_s']:.1f} s of data in {summary['wall_s']:.1f} s", file=out)
    if summary["rejected"]:
        rej = ", ".join(f"{k} {v}" for k, v in summary["rejected"].items())
        print(f"rejected: {rej}", file=out)
    head = f"{'actuator':<14} {'C_t40 m3/(s Pa)':>16} {'x baseline':>10} {'payload kg':>10} " \
           f"{'eta_v':>6} {'eta_m':>6} {'eta_o':>6}  alarms"
    print(head, file=out)
    for name, a in summary["actuators"].items():
        base = a.get("baseline_leak_coeff_40c")
        ct = a.get("leak_coeff_40c")
        ratio = f"{ct / base:.1f}" if ct and base else "-"
        alarms = ", ".join(f"{k} {v}" for k, v in a.get("alarms", {}).items()) or "none"

        def g(k, fmt):
            v = a.get(k)
            return format(v, fmt) if v is not None else "-"
        print(f"{name:<14} {g('leak_coeff_40c', '>16.3e')} {ratio:>10} {g('payload_kg', '>10.1f')} "
              f"{g('eta_v', '>6.3f')} {g('eta_m', '>6.3f')} {g('eta_o', '>6.3f')}  {alarms}", file=out)
    for name, a in summary["actuators"].items():
        c = a.get("cycles")
        if c:
            print(f"{name}: cycle verdicts: {c['flagged']} flagged, {c['passed']} passed, "
                  f"{c['undetermined']} undetermined (band {100 * c['eff_tol']:.2f} %-points)",
                  file=out)
