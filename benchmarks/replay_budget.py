"""Benchmark: where a replay's CPU goes, against the 0.4x-the-read budget of speed targets 1-2.

    python -m benchmarks.replay_budget [--quick] [--runs N] [--minutes M]

Speed target 1 of the fleet issue asks a replay of one actuator (M min at 1 kHz, events,
summary and ``.rrd``) for at most 0.4x the CPU of python-can's ``can.LogReader`` iterating the
same file; target 2 the same of a 10-actuator ``.log`` (1 min each, interleaved). This splits
each replay's CPU into its parts, measured inside the real run (nothing stubbed or left out):
each part's main-thread CPU (``time.thread_time``) is summed around its calls by a wrapper
installed before the CLI starts (a part's figure is its own, without the parts it calls):

- ``EKF step``: ``Estimator.step`` (the filter, Eqs. 1-6);
- ``envelope monitor``: ``EnvelopeMonitor.update`` (the map of Eqs. 7-9, the zones);
- ``blocks``: ``BlockBuilder.feed`` and ``flush`` (block means, spikes, stuck readings);
- ``twin, rest``: the rest of ``ActuatorTwin.feed_arrays`` and ``flush`` (sequence numbers,
  baseline, cycle verdicts, outputs);
- ``rrd, Python side``: the Rerun sink's ``push_many``, ``flush`` and ``close``;
- ``Rerun's threads``: the process's CPU less its main thread's (Rerun encodes and writes on
  threads of its own);
- ``read, decode, other``: the main thread's remainder (the ``.log`` text parsed, the frames
  decoded through the DBC into samples, the events and summary sinks, the loop).

Each row is what the recording costs beyond the replay of a 2 s one, and the start-up row is
the whole of that 2 s replay (imports, the DBC, the sinks' set-up, opening and closing the
files): the rows add up to the replay's CPU. Beside each part, the replay's ratio to the read
if that part cost nothing (the replay without the timers, less the part's share of the timed
one: they are separate runs, and a slow spell in one would carry over): whether a rewrite of
that part alone could reach 0.4x. And the same without the twin's four parts together (the
filter, the monitor, the blocks and the twin's rest beyond the 2 s replay: a twin that cost
nothing, better than any compiled one could do), which leaves the read, the decode, the sinks
and the imports. The timed replay, the plain one and the read alternate (least CPU of
``--runs``, default 3: another job's load only ever adds); the timers' own cost is the timed
replay's CPU less the plain one's.
"""

from __future__ import annotations

import json
import math
import sys
import sysconfig
import tempfile
import time
from pathlib import Path

from benchmarks import common as C
from benchmarks.replay_throughput import read_floor_cmd, replay_cmd
from benchmarks.speed_targets import target_runs

PARTS = ("ekf", "envelope", "blocks", "twin", "rrd")
LABELS = ("EKF step", "envelope monitor", "blocks", "twin, rest", "rrd, Python side")
# the twin's parts (twin/): what a compiled twin could take away; the rest is I/O and imports
TWIN_LABELS = LABELS[:4]


def _install_timers(acc: dict[str, float]) -> None:
    """Wrap each part's entry points with a main-thread CPU accumulator (nesting subtracts:
    a part's figure is its own, without the parts it calls)."""
    from hydrotwin.adapters.rerun.sink import RerunDashboard
    from hydrotwin.twin.actuator import ActuatorTwin
    from hydrotwin.twin.blocks import BlockBuilder
    from hydrotwin.twin.envelope import EnvelopeMonitor
    from hydrotwin.twin.estimator import Estimator

    stack: list[float] = []  # CPU of the inner parts, per open call

    def timed(part: str, fn):
        def wrapper(*a, **kw):
            t0 = time.thread_time()
            stack.append(0.0)
            try:
                return fn(*a, **kw)
            finally:
                inner = stack.pop()
                spent = time.thread_time() - t0
                acc[part] += spent - inner
                if stack:
                    stack[-1] += spent
        return wrapper

    for cls, names, part in ((Estimator, ("step",), "ekf"), (EnvelopeMonitor, ("update",), "envelope"),
                             (BlockBuilder, ("feed", "flush"), "blocks"),
                             (ActuatorTwin, ("feed_arrays", "flush"), "twin"),
                             (RerunDashboard, ("push_many", "flush", "close"), "rrd")):
        for name in names:
            setattr(cls, name, timed(part, getattr(cls, name)))


def third_party_modules() -> list[str]:
    """The top-level packages in ``sys.modules`` loaded from site-packages, in import order."""
    roots = {sysconfig.get_paths()[k] for k in ("purelib", "platlib")}
    names = []
    for name, mod in list(sys.modules.items()):
        f = getattr(mod, "__file__", None)
        if "." not in name and not name.startswith("_") and f and any(f.startswith(r) for r in roots):
            names.append(name)
    return [n for n in names if n != "hydrotwin"]


def child(argv: list[str]) -> int:
    """Run ``hydrotwin`` with the timers; print the parts (and the third-party packages the run
    imported) as one JSON line on stderr."""
    acc = dict.fromkeys(PARTS, 0.0)
    _install_timers(acc)
    from hydrotwin.adapters.cli.main import main

    rc = main(argv)
    acc["main_thread"] = time.thread_time()
    acc["process"] = time.process_time()
    acc["modules"] = third_party_modules()
    print("BUDGET " + json.dumps(acc), file=sys.stderr)
    return rc


_FLOOR = """import importlib, sys
for name in sys.argv[2:]:
    importlib.import_module(name)
from hydrotwin.twin import ekf_kernels
ekf_kernels.load(sys.argv[1])
ekf_kernels.load_blocks(sys.argv[1])
"""


def _parts(stderr: str) -> dict[str, float]:
    line = next(ln for ln in stderr.splitlines() if ln.startswith("BUDGET "))
    return json.loads(line[len("BUDGET "):])


def _timed_run(log: Path, out: Path) -> dict[str, float]:
    r = C.run([C.PY, "-m", "benchmarks.replay_budget", "--child", "--"] + replay_cmd(log, out)[3:],
              every_s=1.0)
    parts = _parts(r.stderr)
    parts["total"] = r.cpu_s  # the whole process, from wait4's rusage
    summary = json.loads((out / "summary.json").read_text())
    parts["n_blocks"] = sum(a["blocks"] for a in summary["actuators"].values())
    return parts


def floor_cmd(modules: list[str], kernels: str = "auto") -> list[str]:
    """The floor's process: ``modules`` imported in turn and the kernels' compiled code loaded as
    a replay loads it; nothing else."""
    return [C.PY, "-c", _FLOOR, kernels, *modules]


def measure(log: Path, short: Path, runs: int, out: Path) -> dict:
    """Least-CPU runs of the replay of ``log`` and of ``short`` (with the timers) and of the
    read of ``log``, alternating. Each part's row is what ``log`` costs beyond ``short``, and
    the start-up row is the whole of ``short``: the rows add up to the replay's CPU."""
    best: dict[str, dict[str, float]] = {}
    read_cpu = plain_cpu = floor_cpu = float("inf")
    loads = []
    for _ in range(runs):
        loads.append(C.loadavg())
        for name, f in (("long", log), ("short", short)):
            parts = _timed_run(f, out)
            if name not in best or parts["total"] < best[name]["total"]:
                best[name] = parts
        plain_cpu = min(plain_cpu, C.run(replay_cmd(log, out), every_s=1.0).cpu_s)
        read_cpu = min(read_cpu, C.run(read_floor_cmd(log), every_s=1.0).cpu_s)
        floor_cpu = min(floor_cpu, C.run(floor_cmd(best["short"]["modules"]), every_s=1.0).cpu_s)
    lg, sh = best["long"], best["short"]

    def other(d: dict[str, float]) -> float:
        return d["main_thread"] - sum(d[p] for p in PARTS)

    def threads(d: dict[str, float]) -> float:
        return d["total"] - d["main_thread"]

    rows = {"start-up (a 2 s replay)": sh["total"]}
    rows.update((label, lg[p] - sh[p]) for p, label in zip(PARTS, LABELS))
    rows["Rerun's threads"] = threads(lg) - threads(sh)
    rows["read, decode, other"] = other(lg) - other(sh)
    budget = 0.4 * read_cpu
    blocks = lg["n_blocks"]
    floor = {"modules": sh["modules"], "cpu_s": floor_cpu,
             # what the target leaves the pipeline a block, against what it costs now
             "budget_left_us_per_block": (budget - floor_cpu) / blocks * 1e6,
             "replay_us_per_block": (plain_cpu - floor_cpu) / blocks * 1e6}
    return {"total_cpu_s": lg["total"], "plain_cpu_s": plain_cpu, "read_cpu_s": read_cpu,
            "timers_cpu_s": lg["total"] - plain_cpu, "parts_cpu_s": rows,
            "budget_cpu_s": budget, "blocks": blocks, "floor": floor, "loadavg": loads,
            "runs": runs, "raw": {"long": lg, "short": sh}}


def figures(label: str, doc: dict) -> list[dict]:
    """The replay (without the timers) against the read; then one figure per part (its share of
    the timed replay): the replay's ratio to the read were that part free."""
    total, plain, read = doc["total_cpu_s"], doc["plain_cpu_s"], doc["read_cpu_s"]
    figs = [C.figure(f"{label}: replay / read, CPU", "<= 0.4x", plain, "s", plain <= 0.4 * read,
                     reference=read, ratio=plain / read),
            C.figure("... the same with the timers (their cost)", "-", total, "s", None,
                     reference=plain, ratio=total / plain)]
    def without(label: str, s: float) -> dict:
        # the part's share of the timed replay taken off the plain one: the two are separate
        # runs, and seconds of one taken off the other would carry a slow spell across
        rest = plain * (1.0 - s / total)
        return C.figure(f"... without {label} ({s / total:.0%})", "<= 0.4x", rest, "s", None,
                        reference=read, ratio=rest / read, part_cpu_s=s)

    figs += [without(name, s) for name, s in doc["parts_cpu_s"].items()]
    # the twin's four parts together: what the replay would cost were the whole twin free (a
    # compiled twin's best case), the read, the decode, the sinks and the imports left
    twin = sum(doc["parts_cpu_s"].get(label, 0.0) for label in TWIN_LABELS)
    figs.append(without(f"the whole twin ({' + '.join(TWIN_LABELS)})", twin))
    fl = doc["floor"]
    left, per_block = fl["budget_left_us_per_block"], fl["replay_us_per_block"]
    figs += [C.figure("... the floor: third-party imports and the kernels' cache alone", "-",
                      fl["cpu_s"], "s", None, reference=doc["budget_cpu_s"],
                      ratio=fl["cpu_s"] / doc["budget_cpu_s"]),
             # (the floor above the budget leaves nothing: no pipeline is fast enough, ratio inf)
             C.figure(f"... the pipeline a block beyond the floor ({doc['blocks']} blocks)",
                      "<= what 0.4x leaves", per_block, "us", per_block <= left,
                      reference=left, ratio=per_block / left if left > 0 else math.inf)]
    return figs


def main(argv=None) -> dict:
    tr = target_runs(argv, __doc__.splitlines()[0])
    quick = tr.quick
    short = C.bench_log(2.0)
    with tempfile.TemporaryDirectory(prefix="ht-budget-") as d:
        t1 = measure(tr.one_log, short, tr.runs, Path(d))
        t2 = measure(tr.ten_log, short, tr.runs, Path(d))
    figs = (figures(f"T1 1 actuator {tr.minutes:g} min", t1)
            + figures(f"T2 10 actuators x {tr.per_node_s:g} s", t2))
    if quick:
        for f in figs:
            f["pass"] = None  # a minute is mostly start-up: the targets are for 10 min
    doc = {"command": " ".join(["python -m benchmarks.replay_budget", *(argv if argv is not None
                                                                        else sys.argv[1:])]),
           "one_actuator": t1, "ten_actuators": t2, "figures": figs}
    return C.publish("replay_budget", "Where a replay's CPU goes (speed targets 1 and 2)", doc,
                     quick)


if __name__ == "__main__":
    if "--child" in sys.argv:
        raise SystemExit(child(sys.argv[sys.argv.index("--") + 1:]))
    main()
