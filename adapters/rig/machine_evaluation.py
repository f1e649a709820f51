"""Grading the twin on bench truth through a machine's own layout (``[can]`` of a config).

Same plant and sensors as ``evaluation.run_graded``, but the frames are the machine's: cantools
encodes each mapped message at its DBC cycle time (``MachineEncoder``; no counters, optional
jitter and other ECUs' traffic), and ``MachineDecoder`` reads them back (clock from the
timestamps, rates from the data) into a twin configured for those rates.
"""

from __future__ import annotations

import numpy as np

from hydrotwin.twin.actuator import Twin, TwinConfig
from hydrotwin.twin.params import Params

from hydrotwin.adapters.can.machine import MachineMap
from hydrotwin.adapters.can.machine_decoder import MachineDecoder, attach, frame_arrays
from hydrotwin.adapters.can.machine_encoder import MachineEncoder, machine_resolutions
from hydrotwin.adapters.rig.evaluation import EST_KEYS, TRUTH_KEYS, Graded, aligned
from hydrotwin.adapters.rig.runner import Bench, dbc_resolutions


def run_graded_machine(scenario, machine: MachineMap, seed: int = 1, specs=None,
                       duration_s: float | None = None, params: Params | None = None,
                       config: TwinConfig | None = None, chunk_s: float = 10.0,
                       jitter_s: float = 0.0005, other_traffic: bool = True) -> Graded:
    res = {**dbc_resolutions(), **machine_resolutions(machine)}
    bench = Bench(params, scenario, seed=seed, specs=specs, resolution=res)
    enc = MachineEncoder(machine, sa=0x21, jitter_s=jitter_s, other_traffic=other_traffic, seed=seed)
    twin = Twin(bench.plant.params, config or TwinConfig())
    dec = MachineDecoder(machine, attach(twin, machine))
    est_rows: list[tuple] = []
    t_rows: list[float] = []
    truth_t: list[np.ndarray] = []
    truth_cols: dict[str, list[np.ndarray]] = {k: [] for k in TRUTH_KEYS}
    events: list = []

    def feed(cols):
        for c in cols:
            for o in twin.feed_arrays(c.actuator, c.seq, c.t_s, c.values, c.faulty, c.clock):
                events.extend(o.events)
                if o.estimate is not None:
                    e = o.estimate
                    t_rows.append(e.t_s)
                    est_rows.append(tuple(_num(getattr(e, k, None)) for k in EST_KEYS))

    for chunk in bench.chunks(duration_s, chunk_s):
        msgs, _ = enc.encode(chunk)
        truth_t.append(chunk.t_s)
        for k in TRUTH_KEYS:
            truth_cols[k].append(np.asarray(chunk.truth[k], dtype=float))
        feed(dec.feed_arrays(*frame_arrays(msgs))[0])
    feed(dec.finish()[0])
    for o in twin.flush():
        events.extend(o.events)
    t, est, truth = aligned(t_rows, est_rows, truth_t, truth_cols)
    name = machine.actuator_name(0x21)
    a = twin.actuators[name]
    g = Graded(bench.scenario.name, seed, t, est, truth, events, a.summary(), a.baseline.leak_coeff_40c)
    g.rejects = dict(dec.rejects)
    g.other_ids = dict(dec.other_ids)
    g.period_s = a.config.block.sample_period_s
    return g


def _num(x) -> float:
    try:
        return float(x)
    except (TypeError, ValueError):
        return float("nan")
