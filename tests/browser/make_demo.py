"""Build a realistic dashboard recording: plant -> sensors -> twin -> RerunDashboard.

Usage: python tests/browser/make_demo.py OUT.rrd [seconds] [scenario]
Falls back to synthetic outputs if the plant pipeline fails (prints which one was used).
"""

from __future__ import annotations

import os
import sys
import time

os.environ.setdefault("RERUN_ANALYTICS", "0")

import numpy as np  # noqa: E402

from hydrotwin.adapters.rerun.sink import RerunDashboard  # noqa: E402
from hydrotwin.twin.sample import SENSORS  # noqa: E402


def plant_outputs(seconds: float, scenario: str = "nominal", name: str = "bench/arm"):
    """Outputs of the real pipeline for ``seconds`` of the scenario."""
    from hydrotwin.twin.plant import simulator as plant
    from hydrotwin.adapters.rig import scenario_files as scenarios
    from hydrotwin.twin.params import Params
    from hydrotwin.twin.plant.sensors import SensorModel
    from hydrotwin.twin.actuator import ActuatorTwin, TwinConfig

    params = Params()
    truth = plant.simulate(params, scenarios.load_builtin(scenario), seconds)
    values, faulty = SensorModel(seed=1).measure(truth)
    t = np.asarray(truth["t_s"], dtype=float)
    v = np.column_stack([values[s] for s in SENSORS])
    f = np.column_stack([faulty[s] for s in SENSORS])
    seq = np.arange(len(t)) % 256
    twin = ActuatorTwin(name, params, TwinConfig())
    outs = []
    for i in range(0, len(t), 1000):  # 1 s chunks, as a live feed would come
        outs += twin.feed_arrays(seq[i:i + 1000], t[i:i + 1000], v[i:i + 1000], f[i:i + 1000])
    outs += twin.flush()
    return outs, params


def main(argv: list[str]) -> int:
    out = argv[1] if len(argv) > 1 else "demo.rrd"
    seconds = float(argv[2]) if len(argv) > 2 else 60.0
    scenario = argv[3] if len(argv) > 3 else "nominal"
    t0 = time.perf_counter()
    outs, params = plant_outputs(seconds, scenario)
    t1 = time.perf_counter()
    sink = RerunDashboard(path=out, params=params, source=f"demo:{scenario}:{seconds:g}s")
    for o in outs:
        sink.push(o)
    sink.close()
    t2 = time.perf_counter()
    n_ev = sum(len(o.events) for o in outs)
    print(f"outputs {len(outs)} events {n_ev} pipeline {t1 - t0:.1f}s sink {t2 - t1:.2f}s "
          f"({1e6 * (t2 - t1) / max(len(outs), 1):.1f} us/output) size {os.path.getsize(out)} B")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
