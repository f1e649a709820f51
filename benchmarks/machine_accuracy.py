"""Accuracy at a machine's rates: the same plant through the example J1939 DBC
(configs/example-j1939.toml: pressures, position, flow and valve at 100 Hz; oil temperature,
shaft speed and torque at 10 Hz; no counters; +-0.5 ms timestamp jitter; engine traffic beside
it) against the 1 kHz contract on the same plant and seed.

    python benchmarks/machine_accuracy.py [--block-ms MS] [--seed N] [--json FILE]

Rows: a 20x seal step alarmed within 15 s and never before; 10 min of a healthy warm-up with no
event of any kind; efficiencies within 0.5 point of the 1 kHz contract; payload within 5 %.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def rows(seed: int = 1, block_ms: int | None = None) -> list[dict]:
    from hydrotwin.adapters.can.machine import load_machine
    from hydrotwin.adapters.rig.evaluation import efficiency_errors, payload_error, run_graded
    from hydrotwin.adapters.rig.machine_evaluation import run_graded_machine
    from hydrotwin.adapters.rig.scenario_files import load_builtin

    from dataclasses import replace

    from hydrotwin.twin.actuator import TwinConfig

    m = load_machine(ROOT / "configs" / "example-j1939.toml")
    cfg = TwinConfig()
    if block_ms:  # blocks of exactly this length at the machine's rate (default: the twin's own)
        cfg = replace(cfg, block=replace(cfg.block, block_samples=block_ms, sample_period_s=1e-3,
                                         min_block_samples=1))
    out = []

    g = run_graded_machine(load_builtin("seal-failure"), m, seed=seed, config=cfg)
    t_step = 60.0
    alarms = [e.t for e in g.events if e.kind == "leakage" and e.severity == "alarm" and e.state == "raised"]
    before = [e for e in g.events if e.state == "raised" and e.t < t_step]
    delay = (alarms[0] - t_step) if alarms else float("nan")
    out.append({"row": "seal-failure (C_t x20 at 60 s)", "must": "leakage alarm within 15 s, none before",
                "figure": f"alarm {delay:.2f} s after the step; {len(before)} events before",
                "holds": bool(alarms) and 0 <= delay <= 15 and not before, "delay_s": delay})

    g = run_graded_machine(load_builtin("warm-up"), m, seed=seed, duration_s=600.0, config=cfg)
    t55 = g.crossing("t_oil_c", 55.0)  # the scenario's oil reaches 55 C near the end of 10 min
    early = [e for e in g.events if not (e.kind == "over_temperature" and e.severity == "warning"
                                         and e.t >= t55)]
    warn = [e.t for e in g.events if e.kind == "over_temperature" and e.state == "raised"]
    out.append({"row": "warm-up, 10 min (20 C to 55 C)",
                "must": "no event of any kind (but the 55 C warning once the oil truly reaches 55 C)",
                "figure": f"{len(early)} events; the 55 C warning "
                          + (f"{warn[0] - t55:+.2f} s from the true crossing at {t55:.0f} s" if warn else "not raised"),
                "holds": not early})

    gm = run_graded_machine(load_builtin("nominal"), m, seed=seed, duration_s=600.0, config=cfg)
    gc = run_graded(load_builtin("nominal"), seed=seed, duration_s=600.0)
    em, ec = efficiency_errors(gm), efficiency_errors(gc)
    worst = max(abs(em[k] - ec[k]) for k in em)
    out.append({"row": "nominal 10 min: efficiencies vs the 1 kHz contract",
                "must": "eta_v, eta_m, eta_o median errors within 0.5 point of the contract's",
                "figure": (f"machine {em['eta_v']:.4f} / {em['eta_m']:.4f} / {em['eta_o']:.4f}, contract "
                           f"{ec['eta_v']:.4f} / {ec['eta_m']:.4f} / {ec['eta_o']:.4f}; worst difference "
                           f"{100 * worst:.2f} point"),
                "holds": worst <= 0.005})
    pm, pc = payload_error(gm), payload_error(gc)
    out.append({"row": "nominal 10 min: payload", "must": "within 5 %",
                "figure": f"machine {100 * pm:.2f} %, contract {100 * pc:.2f} %", "holds": pm <= 0.05})
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", metavar="FILE")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--block-ms", type=int, metavar="MS", help="the machine's blocks (default: the twin's)")
    a = ap.parse_args()
    t0 = time.time()
    r = rows(a.seed, a.block_ms)
    for x in r:
        print(f"| {x['row']} | {x['must']} | {x['figure']} | {'yes' if x['holds'] else 'NO'} |")
    print(f"({time.time() - t0:.0f} s)", file=sys.stderr)
    if a.json:
        Path(a.json).write_text(json.dumps({"command": "python benchmarks/machine_accuracy.py", "seed": a.seed,
                                            "rows": r}, indent=1) + "\n")
    return 0 if all(x["holds"] for x in r) else 1


if __name__ == "__main__":
    sys.exit(main())
