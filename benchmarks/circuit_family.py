"""The twin on a family of circuits it has never seen: worst case over random plants.

    nice python benchmarks/circuit_family.py [--plants 30] [--kinds healthy,pump-wear] \
        [--jobs 2] [--json benchmarks/results/circuit_family.json]

Each plant of ``hydrotwin.twin.plant.family`` (unloading or not, open or closed centre, lift
near or well below the relief, bulk modulus, volumes, valve, duty cycle, sensor classes) runs
each scenario kind through the bench, the DBC frames and the decoder into the twin with its one
default configuration (``hydrotwin.adapters.rig.evaluation.run_member``). The checks are
``grade`` below; the table printed is the worst case over plants, with coverage (truth within
+-2 sigma, blocks after the baseline, a step's first seconds left out as ``coverage`` says)
beside the errors. Plants where the data cannot tell the meter's gain from the pump's leakage (``Member.separable`` False: no low-pressure phase, relief
open while lifting) are graded on what the twin can do there: say so.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from hydrotwin.adapters.errors import UserError
from hydrotwin.adapters.rig.evaluation import (COVERAGE_KEYS, SEAL_STEP_DETECTION_S, coverage,
                                               healthy_errors, leak_ratio_truth, loaded_mask,
                                               map_eta_o, payload_error, run_member)
from hydrotwin.twin.plant.family import KINDS, draw

ALARMS = ("leakage", "efficiency", "over_temperature", "over_pressure", "sensor_fault", "stale")


def _raised(g, kinds, after=-math.inf):
    return [e for e in g.events if e.state == "raised" and e.kind in kinds and e.t >= after]


def _machine(path: str | None):
    """The machine layout of ``path`` (a config with a ``[can]`` table), loaded once per process."""
    if path is None:
        return None
    if path not in _MACHINES:
        from hydrotwin.adapters.can.machine import load_machine
        _MACHINES[path] = load_machine(Path(path))
    return _MACHINES[path]


_MACHINES: dict = {}


def grade(kind: str, seed: int, duration_s: float | None = None, machine: str | None = None) -> dict:
    """Run plant ``seed`` under ``kind`` and grade it against the issue's targets; through the
    machine layout of config ``machine`` (its own DBC, rates, no counters) instead of our DBC
    contract at 1 kHz when given."""
    m = draw(kind, seed, duration_s)
    t0 = time.time()
    mm = _machine(machine)
    if mm is None:
        g = run_member(m)
    else:
        from hydrotwin.adapters.rig.machine_evaluation import run_graded_machine
        g = run_graded_machine(m.scenario, mm, seed=m.seed, specs=m.specs, duration_s=m.duration_s)
    cov = coverage(g)
    r = {"kind": kind, "seed": seed, "circuit": m.circuit, "lift_near_relief": m.lift_near_relief,
         "separable": m.separable, "flow_class": m.flow_class,
         "coverage": {k: round(cov[k], 4) for k in COVERAGE_KEYS},
         "ambiguity_flagged": bool(_raised(g, ("ambiguity",))),
         "summary_ambiguity": g.summary.get("ambiguity")}
    ok_cov = all(cov[k] >= 0.9 for k in COVERAGE_KEYS)
    checks: dict[str, bool] = {"coverage": ok_cov}
    if kind in ("healthy", "warm-up", "payload"):
        ev = _raised(g, ALARMS)
        err = healthy_errors(g)
        r.update(events=[f"{e.kind}: {e.message}" for e in ev], eta_v_err=err["eta_v"],
                 eta_m_err=err["eta_m"], payload_err=payload_error(g))
        tol_v = 0.01 if m.separable else max(0.01, m.flow_class)
        # within a point, or within the meter's class and flagged where the physics cannot tell
        # (the family's meters are of the 0.5 % and 1 % class: a point either way)
        # (a plant drawn with its lift near the relief may still lift with the relief shut:
        # then the piston measures the delivery, and the twin rightly separates)
        checks.update(no_event=not ev, eta_v=err["eta_v"] <= tol_v, eta_m=err["eta_m"] <= 0.01,
                      payload=r["payload_err"] <= 0.05,
                      flagged=m.separable or r["ambiguity_flagged"] or err["eta_v"] <= 0.01)
    elif kind == "seal-step":
        t = g.first_raise("leakage", "alarm")
        j = min(np.searchsorted(g.t, 90.0), len(g.t) - 1)
        e = g.est["leak_coeff_40c"][j] / g.truth["leak_coeff_40c_m3_per_s_pa"][j] - 1
        r.update(alarm_delay_s=t - 60.0, leak_err=float(e),
                 early=len([x for x in g.raised("leakage") if x.t < 60.0]),
                 # every block, the 10 s the step is given to be seen included
                 leak_coverage_through_step=round(coverage(g, after_step_s=0.0)["leak_40c"], 4))
        checks.update(alarm=60.0 <= t <= 60.0 + SEAL_STEP_DETECTION_S, leak=abs(e) <= 0.25,
                      no_early=r["early"] == 0)
    elif kind == "seal-wear":
        ratio = leak_ratio_truth(g)
        t10 = float(g.t[np.flatnonzero(ratio > 10.0)[0]])
        t5 = float(g.t[np.flatnonzero(ratio > 5.0)[0]])
        t = g.first_raise("leakage", "alarm")
        r.update(alarm_from_10x_s=t - t10, alarm_after_5x_s=t - t5)
        checks.update(alarm=t5 <= t <= t10 + 10.0)
    elif kind == "pump-wear":
        d = map_eta_o(g, m.params) - g.truth["eta_v"] * g.truth["eta_m"]
        lm = loaded_mask(g, 0.0)
        i3, i15 = np.flatnonzero(lm & (d > 0.03)), np.flatnonzero(lm & (d > 0.015))
        t3 = float(g.t[i3[0]]) if len(i3) else math.inf
        t15 = float(g.t[i15[0]]) if len(i15) else math.inf
        t = g.first_raise("efficiency")
        r.update(alarm_from_3pt_s=t - t3, alarm_after_15pt_s=t - t15,
                 meter_events=len(_raised(g, ("sensor_fault",))))
        checks.update(alarm=t15 <= t <= t3 + 30.0, no_meter_event=r["meter_events"] == 0)
    elif kind == "meter-drift":
        eff = _raised(g, ("efficiency",))
        meter = [e for e in _raised(g, ("sensor_fault",), 100.0) if e.sensor == "q_pump"]
        r.update(step=m.meter_step, efficiency_alarms=len(eff),
                 meter_event_delay_s=(meter[0].t - 100.0) if meter else math.inf)
        if m.separable or not r["ambiguity_flagged"]:
            # the target; also where the plant lifts near its relief but the twin separated:
            # then it must be right
            checks.update(no_efficiency=not eff, meter_event=r["meter_event_delay_s"] <= 30.0)
        else:
            # the data cannot tell: what the twin can do is say so, and name the meter
            checks.update(flagged=r["ambiguity_flagged"],
                          named=all("flow meter" in e.message for e in eff))
    elif kind == "sensor-faults":
        bad = _raised(g, ("leakage", "efficiency"))
        r.update(false_alarms=[e.message for e in bad])
        checks.update(no_false_alarm=not bad)
    r["checks"] = {k: bool(v) for k, v in checks.items()}
    r["passed"] = all(r["checks"].values())
    r["wall_s"] = round(time.time() - t0, 1)
    return _plain(r)


def _plain(v):
    """JSON-ready: numpy scalars to Python, non-finite floats to None."""
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return float(v) if math.isfinite(v) else None
    return v


def _fmt(x, unit="", scale=1.0, digits=2):
    return "n/a" if x is None else f"{scale * x:.{digits}f}{unit}"


def table(rows: list[dict]) -> str:
    """Markdown: per scenario, plants passing, and the worst case of each figure."""
    out = ["| scenario | plants (passed) | worst case over plants | worst coverage eta_v / eta_m / eta_o / payload / C_t40 |",
           "|---|---|---|---|"]
    for kind in KINDS:
        rs = [r for r in rows if r["kind"] == kind]
        if not rs:
            continue
        npass = sum(r["passed"] for r in rs)
        cov = " / ".join(f"{100 * min(r['coverage'][k] for r in rs):.0f} %" for k in COVERAGE_KEYS)
        sep = [r for r in rs if r["separable"]]
        amb = [r for r in rs if not r["separable"]]

        def worst(key, pool, f=max):
            v = [r[key] for r in pool if r.get(key) is not None]
            return f(v) if v else None
        if kind in ("healthy", "warm-up", "payload"):
            ev = sum(len(r["events"]) for r in rs)
            fig = (f"events {ev}; |eta_v| {_fmt(worst('eta_v_err', sep), ' pt', 100)} separable, "
                   f"{_fmt(worst('eta_v_err', amb), ' pt', 100)} ambiguous (flagged "
                   f"{sum(r['ambiguity_flagged'] for r in amb)}/{len(amb)}); "
                   f"|eta_m| {_fmt(worst('eta_m_err', rs), ' pt', 100)}; payload "
                   f"{_fmt(worst('payload_err', rs), ' %', 100)}")
        elif kind == "seal-step":
            fig = (f"alarm {_fmt(worst('alarm_delay_s', rs), ' s')} after the step; leak "
                   f"{_fmt(max(abs(r['leak_err']) for r in rs), ' %', 100, 1)} of truth 30 s after; "
                   f"C_t coverage through the step's first {SEAL_STEP_DETECTION_S:g} s "
                   f"{_fmt(worst('leak_coverage_through_step', rs, min), ' %', 100, 1)}")
        elif kind == "seal-wear":
            fig = (f"alarm {_fmt(worst('alarm_from_10x_s', rs), ' s')} from 10x (latest); "
                   f"{_fmt(worst('alarm_after_5x_s', rs, min), ' s')} after 5x (earliest)")
        elif kind == "pump-wear":
            fig = (f"separable: departure {_fmt(worst('alarm_from_3pt_s', sep), ' s')} from 3 points "
                   f"(latest), {_fmt(worst('alarm_after_15pt_s', sep, min), ' s')} after 1.5 points "
                   f"(earliest); ambiguous: {_fmt(worst('alarm_from_3pt_s', amb), ' s')} / "
                   f"{_fmt(worst('alarm_after_15pt_s', amb, min), ' s')}; meter events "
                   f"{sum(r['meter_events'] for r in rs)}")
        elif kind == "meter-drift":
            fig = (f"separable: efficiency departures {sum(r['efficiency_alarms'] for r in sep)}, "
                   f"meter event {_fmt(worst('meter_event_delay_s', sep), ' s')} after the drift "
                   f"(latest); ambiguous: flagged {sum(r['ambiguity_flagged'] for r in amb)}/{len(amb)}, "
                   f"departures {sum(r['efficiency_alarms'] for r in amb)} (naming the meter)")
        else:
            fig = f"leakage/efficiency false alarms {sum(len(r['false_alarms']) for r in rs)}"
        out.append(f"| {kind} | {len(rs)} ({npass}) | {fig} | {cov} |")
    return "\n".join(out)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plants", type=int, default=30)
    ap.add_argument("--first", type=int, default=0, help="first plant seed")
    ap.add_argument("--kinds", default=",".join(KINDS))
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--json", metavar="FILE")
    ap.add_argument("--machine", metavar="CONFIG",
                    help="through this machine's own layout (a config with [can], e.g. "
                         "configs/example-j1939.toml) instead of the 1 kHz DBC contract")
    args = ap.parse_args()
    if args.machine is not None:  # checked here: a bad file is one line, not a worker's traceback
        try:
            if _machine(args.machine) is None:
                raise ValueError(f"{args.machine}: no [can] table (a machine's layout)")
        except (OSError, ValueError, UserError) as exc:
            print(f"--machine: {exc}", file=sys.stderr)
            return 2
    kinds = [k for k in args.kinds.split(",") if k]
    for k in kinds:
        if k not in KINDS:
            print(f"unknown scenario kind '{k}' (known: {', '.join(KINDS)})", file=sys.stderr)
            return 2
    # plant by plant, every kind for each: a run stopped early still covers every kind
    jobs = [(k, s) for s in range(args.first, args.first + args.plants) for k in kinds]
    rows: list[dict] = []
    t0 = time.time()
    with ProcessPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        for r in pool.map(grade, *zip(*jobs), [None] * len(jobs), [args.machine] * len(jobs)):
            rows.append(r)
            fail = [k for k, v in r["checks"].items() if not v]
            print(f"{r['kind']} #{r['seed']} {r['circuit']} {'near' if r['lift_near_relief'] else 'below'}"
                  f" {'PASS' if r['passed'] else 'FAIL ' + ','.join(fail)} ({r['wall_s']} s)", flush=True)
            if args.json:  # written as it goes: a long run can be read before it ends
                Path(args.json).write_text(json.dumps({"rows": rows}, indent=1) + "\n")
    print(table(rows))
    print(f"{sum(r['passed'] for r in rows)}/{len(rows)} plant runs pass all checks, "
          f"{time.time() - t0:.0f} s")
    if args.json:
        Path(args.json).write_text(json.dumps({"table": table(rows), "rows": rows}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
