"""The accuracy table of README: the twin graded on bench truth, scenario by scenario.

    python benchmarks/accuracy.py [--variant seed1|seed7-biased|all] [--json FILE]

Same runs and the same checks as tests/test_accuracy.py (hydrotwin.adapters.rig.evaluation), printed as the
figure each requirement is about: errors, detection delays, false alarms.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from hydrotwin.adapters.rig.evaluation import (ALARM_KINDS, efficiency_errors,  # noqa: E402
                                 loaded_mask, map_eta_o, payload_error)
from test_accuracy import VARIANTS, graded, truth_crossings  # noqa: E402
from hydrotwin.twin.params import Params  # noqa: E402
from hydrotwin.adapters.rig.scenario_files import load_builtin  # noqa: E402


def alarms(g, kinds):
    return sum(1 for e in g.events if e.state == "raised" and e.kind in kinds)


def row_nominal(v):
    g = graded("nominal", v, 600.0)
    e = efficiency_errors(g)
    return {"scenario": "nominal 10 min", "figures": f"|eta_v| {e['eta_v']:.4f}, |eta_m| {e['eta_m']:.4f}, "
            f"|eta_o| {e['eta_o']:.4f}; payload {100 * payload_error(g):.2f} %; alarms "
            f"{alarms(g, ALARM_KINDS + ('sensor_fault', 'stale'))}"}


def row_warm_up(v):
    g = graded("warm-up", v, 680.0)
    t55 = g.crossing("t_oil_c", 55.0)
    w = g.first_raise("over_temperature", "warning")
    return {"scenario": "warm-up", "figures": f"leakage/efficiency alarms {alarms(g, ('leakage', 'efficiency'))}; "
            f"55 C warning {w - t55:+.2f} s from truth crossing"}


def row_payload(v):
    g = graded("payload", v)
    return {"scenario": "payload", "figures": f"payload error {100 * payload_error(g):.2f} % (median); "
            f"leakage alarms {alarms(g, ('leakage',))}"}


def row_seal_failure(v):
    g = graded("seal-failure", v)
    t = g.first_raise("leakage", "alarm")
    j = np.searchsorted(g.t, 90.0)
    err = g.est["leak_coeff_40c"][j] / g.truth["leak_coeff_40c_m3_per_s_pa"][j] - 1
    return {"scenario": "seal-failure", "figures": f"leakage alarm {t - 60:.2f} s after the step; "
            f"leak estimate {100 * err:+.1f} % of truth 30 s after"}


def row_seal_wear(v):
    g = graded("seal-wear", v, 240.0)
    t10, t5 = truth_crossings(g, 10.0, 5.0)
    t = g.first_raise("leakage", "alarm")
    return {"scenario": "seal-wear", "figures": f"alarm {t - t10:+.2f} s from truth crossing 10x; "
            f"{t - t5:.1f} s after truth reached 5x"}


def row_pump_wear(v):
    g = graded("pump-wear", v, 420.0)
    p = load_builtin("pump-wear").params(Params())
    d = map_eta_o(g, p) - g.truth["eta_v"] * g.truth["eta_m"]
    lm = loaded_mask(g, 0.0)
    t3 = float(g.t[np.flatnonzero(lm & (d > 0.03))[0]])
    t15 = float(g.t[np.flatnonzero(lm & (d > 0.015))[0]])
    t = g.first_raise("efficiency")
    return {"scenario": "pump-wear", "figures": f"efficiency alarm {t - t3:+.1f} s from truth 3 points "
            f"below the map; {t - t15:.1f} s after 1.5 points"}


def row_cooler(v):
    g = graded("cooler-failure", v, 620.0)
    out = []
    for sev, lvl in (("warning", 55.0), ("alarm", 65.0)):
        out.append(f"{sev} {g.first_raise('over_temperature', sev) - g.crossing('t_oil_c', lvl):+.2f} s")
    return {"scenario": "cooler-failure", "figures": "temperature " + ", ".join(out) +
            f" from truth crossings; efficiency alarms {alarms(g, ('efficiency',))}"}


def row_sensor_faults(v):
    from hydrotwin.twin.plant.sensor_faults import faults_of
    g = graded("sensor-faults", v)
    labels = {"p_cyl_pa": "p_cyl", "x_m": "x", "q_pump_m3_per_s": "q_pump", "t_oil_c": "t_oil"}
    delays = []
    for f in faults_of(load_builtin("sensor-faults"))[0]:
        if f.kind in ("stuck", "dropout"):
            hit = [e.t for e in g.raised("sensor_fault") if e.sensor == labels.get(f.sensor)
                   and e.t >= f.start_s]
            delays.append(f"{labels[f.sensor]} {f.kind} {1e3 * (hit[0] - f.start_s):.0f} ms" if hit
                          else f"{f.sensor} missed")
    return {"scenario": "sensor-faults", "figures": "sensor_fault after " + ", ".join(delays) +
            f"; leakage/efficiency alarms {alarms(g, ('leakage', 'efficiency'))}"}


ROWS = [row_nominal, row_warm_up, row_payload, row_seal_failure, row_seal_wear, row_pump_wear,
        row_cooler, row_sensor_faults]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variant", default="seed1", choices=[*VARIANTS, "all"])
    ap.add_argument("--json", metavar="FILE")
    args = ap.parse_args()
    variants = list(VARIANTS) if args.variant == "all" else [args.variant]
    out = []
    for v in variants:
        for fn in ROWS:
            t0 = time.time()
            r = fn(v)
            r["variant"] = v
            r["wall_s"] = round(time.time() - t0, 1)
            out.append(r)
            print(f"| {r['scenario']} | {v} | {r['figures']} |", flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
