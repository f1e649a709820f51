"""Benchmark: where the filter's step spends its time in a fleet's drains, stage by stage.

    python -m benchmarks.step_stages [--quick] [--actuators N] [--runs N]

``Estimator.step`` runs its measurement stages in order (the paper's models and the estimator's
own: predict, end stops, position, cap pressure, the meter, torque, the windows and continuity,
Eq. 6, the valve's witnesses, then sanitising and the estimate). This builds a copy of
``hydrotwin.twin.estimator`` with a ``perf_counter_ns`` mark between those stages (found by the
comments that open each one; a stage that cannot be found is an error naming it), imports it
from a temporary directory, puts its ``Estimator`` into the twin, and feeds it
``benchmarks.worker_drain.run``'s drains: N actuators (default 100) of the fleet's binary
batches, one message of each a drain, as a live worker takes them. The figures are us a block
per stage, least of ``--runs`` (quick: 1 run, 10 actuators, 2 s of data). The marks add about
0.2 us each: the stages sum to more than the step costs unmarked (``benchmarks.estimator_step``
times it alone). The copy runs the same code; nothing of the package is changed.
"""

from __future__ import annotations

import importlib
import math
import re
import sys
import tempfile
import types
from pathlib import Path

from benchmarks import common as C

# (pattern before which a mark goes, the stage that ends there), in the step's order
MARKS = (
    (r"\n        self\._predict\(dt, held\)\n", "readings, held inputs, valve, hold"),
    (r"\n        sep_now = self\.separation", "predict"),
    (r"\n        r_mu = self\._mu_ratio", "what separates the meter's gain"),
    (r"\n        # 0\. on an end stop", "viscosity, end stops, near a stop"),
    (r"\n        # 1\. position", "0. on an end stop"),
    (r"\n        # 2\. cap pressure", "1. position"),
    (r"\n        # 3\. pump flow", "2. cap pressure"),
    (r"\n        # 4\. shaft torque", "3. pump flow (the meter)"),
    (r"\n        # 5\. continuity", "4. shaft torque"),
    (r"\n        # 6\. pump delivery", "5. the windows, continuity"),
    (r"\n        # 7\. the valve", "6. delivery"),
    (r"\n        self\._learn_floors\(b\.t_s\)\n", "7. the valve's witnesses"),
    (r"\n        self\._sanitise\(\)\n        if not self\.started", "leakage floors"),
    (r"\n        return self\._estimate\(", "sanitise"),
)
ESTIMATE = "the estimate"
STAGES = tuple(name for _, name in MARKS) + (ESTIMATE,)

_CLOCK = '''
import time as _stage_time
_STAGE_NS = {}
_stage_last = [0]


def _stage(name, _pc=_stage_time.perf_counter_ns):
    now = _pc()
    if name is not None:
        _STAGE_NS[name] = _STAGE_NS.get(name, 0) + now - _stage_last[0]
    _stage_last[0] = _pc()


'''


def marked_source(src: str) -> str:
    """The estimator module's source with a mark at each stage's start."""
    for pattern, name in MARKS:
        m = re.search(pattern, src)
        if m is None:
            raise SystemExit(f"step_stages: the estimator has no stage boundary {pattern!r} "
                             f"(the end of {name!r}): update MARKS")
        at = m.start() + 1
        src = src[:at] + f"        _stage({name!r})\n" + src[at:]
    head = "    def step(self, b: Block) -> Estimate | None:\n"
    end = re.compile(r"\n        return self\._estimate\((.*?)\)\n", re.S)
    if head not in src or not end.search(src):
        raise SystemExit("step_stages: Estimator.step's head or its return of the estimate moved: "
                         "update marked_source")
    src = src.replace(head, head + "        _stage(None)\n", 1)
    src = end.sub(lambda m: f"\n        _r = self._estimate({m.group(1)})\n"
                            f"        _stage({ESTIMATE!r})\n        return _r\n", src, count=1)
    return src.replace("\nclass Estimator:", _CLOCK + "class Estimator:", 1)


_MODULE = "_hydrotwin_estimator_stages"


def marked_module() -> types.ModuleType:
    """A fresh module like ``hydrotwin.twin.estimator`` whose ``Estimator.step`` is marked: the
    marked source written as a module file into a private temporary directory and imported
    from there (the import system's own loading: nothing is evaluated from a string)."""
    from hydrotwin.twin import estimator

    src = marked_source(Path(estimator.__file__).read_text(encoding="utf-8"))
    sys.modules.pop(_MODULE, None)
    with tempfile.TemporaryDirectory() as d:
        (Path(d) / f"{_MODULE}.py").write_text(src, encoding="utf-8")
        sys.path.insert(0, d)
        try:
            mod = importlib.import_module(_MODULE)
        finally:
            sys.path.remove(d)
    # everything but the marked class is the package's own (its Estimate, its configs), so the
    # twin and its sinks get the objects they always get
    vars(mod).update({k: v for k, v in vars(estimator).items()
                      if k != "Estimator" and not k.startswith("__")})
    return mod


def stages(pay: list[bytes], n: int, seconds: float) -> tuple[dict[str, float], int]:
    """(us a block per stage, blocks) over ``worker_drain.run``'s drains, the marked step in
    the twin."""
    from benchmarks import worker_drain as W
    from hydrotwin.twin import actuator

    mod = marked_module()
    plain = actuator.Estimator
    actuator.Estimator = mod.Estimator
    try:
        W.run(pay, n, 2.0, 1, True)  # a warm-up: the kernels, the caches
        mod._STAGE_NS.clear()
        W.run(pay, n, seconds, 1, True)
    finally:
        actuator.Estimator = plain
    blocks = n * int(seconds * 50)  # one 20 ms block a message, every stage of every block
    return {k: mod._STAGE_NS.get(k, 0) / blocks / 1e3 for k in STAGES}, blocks


def main(argv=None) -> dict:
    from benchmarks.worker_drain import drain_options

    a, n, runs, seconds, pay, command = drain_options("step_stages", __doc__, argv, 4, 6.0)
    best = dict.fromkeys(STAGES, math.inf)
    blocks = 0
    for _ in range(runs):
        got, blocks = stages(pay, n, seconds)
        best = {k: min(best[k], got[k]) for k in STAGES}
    figs = [C.figure(f"step stage: {k}", "-", v, "us", None) for k, v in best.items()]
    figs.append(C.figure("the step, its stages summed", "-", sum(best.values()), "us", None))
    doc = {"command": command, "actuators": n, "seconds": seconds, "runs": runs, "blocks_timed": blocks,
           "figures": figs}
    return C.publish("step_stages", "The filter's step by stage in a fleet's drains (us a block)",
                     doc, a.quick)


if __name__ == "__main__":
    main()
