"""A family of circuits: random plants as data, for grading the twin on circuits it has never seen.

``draw(kind, seed)`` gives one ``Member``: a scenario (duty cycle, faults, [params.*] overrides,
[[sensor_fault]] tables) and the sensors of that plant. What varies, uniformly unless noted:

- circuit: unloading valve at idle or not; closed or open centre (open centre: the pump is
  unloaded whenever the valve is closed); "paper" circuits have neither (NOTES.md);
- lift pressure near the relief (the valve, at the lift's opening, drops 160-200 bar at full
  flow: the relief is open while lifting) or well below it (90-135 bar: the relief is shut);
- bulk modulus 0.8-1.8 GPa; pump-line volume 0.5 L and dead volume 0.3 L each x0.5-1.5;
- duty cycle 6-20 s (phase durations scale with it), lift command 0.7-1.0, payload 300-900 kg,
  oil 30-45 C at the start;
- sensors: flow meter 0.5 % or 1 % class (noise and gain error within it), pressure gauges
  biased within 0.1 % of 250 bar, torque within 0.5 %, thermometer within 0.1 C.

Scenario kinds (``KINDS``): healthy (10 min, payload changes, warming oil), warm-up, payload,
seal step (C_t x20), seal wear (C_t to x50), pump wear (eta_v 10 points down over 270 s), meter drift
(flow-meter gain +-5..10 %), sensor faults (the ``sensor-faults`` scenario's list). Pure: no I/O;
the same (kind, seed) is always the same plant.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from hydrotwin.twin.params import Params
from hydrotwin.twin.plant.scenario import Scenario, scenario_from_dict
from hydrotwin.twin.plant.sensors import SensorSpec, default_specs

KINDS = ("healthy", "warm-up", "payload", "seal-step", "seal-wear", "pump-wear", "meter-drift",
         "sensor-faults")
CIRCUITS = ("unloading", "open-centre", "paper")  # paper: no unloading, closed centre
DURATION_S = {"healthy": 600.0, "warm-up": 300.0, "payload": 200.0, "seal-step": 100.0,
              "seal-wear": 240.0, "pump-wear": 330.0, "meter-drift": 180.0, "sensor-faults": 160.0}
_KIND_CODE = {k: i for i, k in enumerate(KINDS)}
# the sensor-faults scenario's faults (each > 10 s apart), as [[sensor_fault]] tables
SENSOR_FAULTS: tuple[dict[str, Any], ...] = (
    {"kind": "dropout", "sensor": "p_cyl", "start_s": 45.0, "duration_s": 2.0},
    {"kind": "stuck", "sensor": "q_pump", "start_s": 60.0, "duration_s": 3.0},
    {"kind": "spikes", "sensor": "p_pump", "start_s": 75.0, "duration_s": 5.0, "magnitude_bar": 50.0,
     "rate_hz": 20.0},
    {"kind": "stuck", "sensor": "t_oil", "start_s": 92.0, "duration_s": 3.0},
    {"kind": "dropout", "sensor": "x", "start_s": 108.0, "duration_s": 1.0},
    {"kind": "lost_frames", "message": "motion", "start_s": 122.0, "duration_s": 5.0, "fraction": 0.1},
    {"kind": "wrong_length", "message": "pressure", "start_s": 140.0, "duration_s": 2.0, "count": 5},
)


@dataclass(frozen=True)
class Member:
    """One plant of the family under one scenario kind."""

    kind: str
    seed: int
    circuit: str
    lift_near_relief: bool
    scenario: Scenario
    specs: dict[str, SensorSpec]
    flow_class: float
    meter_step: float = 0.0  # meter-drift: relative gain change
    duration_s: float = 0.0

    @property
    def label(self) -> str:
        return (f"{self.kind} #{self.seed} {self.circuit}, lift "
                f"{'near' if self.lift_near_relief else 'below'} relief")

    @property
    def params(self) -> Params:
        return self.scenario.params(Params())

    @property
    def separable(self) -> bool:
        """Whether the data can tell the meter's gain from the pump's leakage."""
        return self.circuit != "paper" or not self.lift_near_relief


def _phases(cycle_s: float, lift_cmd: float, circuit: str) -> list[dict[str, Any]]:
    f = (0.17, 0.12, 0.22, 0.12, 0.25, 0.12)
    d = [max(round(cycle_s * x, 2), 0.7) for x in f]
    hold_unload = circuit == "open-centre"
    idle_unload = circuit != "paper"
    return [
        {"kind": "lift", "duration_s": d[0], "valve": lift_cmd},
        {"kind": "hold", "duration_s": d[1], "unload": hold_unload},
        {"kind": "lower", "duration_s": d[2], "valve": 1.0},
        {"kind": "hold", "duration_s": d[3], "unload": hold_unload},
        {"kind": "lower", "duration_s": d[4], "valve": 1.0},
        {"kind": "idle", "duration_s": d[5], "unload": idle_unload},
    ]


def draw(kind: str, seed: int, duration_s: float | None = None) -> Member:
    """Plant ``seed`` of the family under scenario ``kind`` (the plant does not depend on the
    kind: seed k is the same circuit in every scenario)."""
    if kind not in KINDS:
        raise ValueError(f"unknown family scenario {kind!r} (known: {', '.join(KINDS)})")
    rng = np.random.default_rng([seed, 0xC1C])
    circuit = CIRCUITS[int(rng.integers(len(CIRCUITS)))]
    near = bool(rng.random() < 0.5)
    beta = float(rng.uniform(0.8e9, 1.8e9))
    v_line = 0.5e-3 * float(rng.uniform(0.5, 1.5))
    v_dead = 0.3e-3 * float(rng.uniform(0.5, 1.5))
    cycle = float(rng.uniform(6.0, 20.0))
    lift_cmd = round(float(rng.uniform(0.7, 1.0)), 3)
    payload = float(rng.uniform(300.0, 900.0))
    t0 = float(rng.uniform(30.0, 45.0))
    # valve drop at full pump flow, fully open: the lift pressure is the load's plus this
    dp_v = float(rng.uniform(160e5, 200e5) if near else rng.uniform(90e5, 135e5))
    q = 45e-3 / 60.0
    area = q / (0.61 * math.sqrt(2.0 * dp_v / 870.0)) / lift_cmd  # at the lift's opening
    # sensors
    flow_class = 0.01 if rng.random() < 0.5 else 0.005
    specs = default_specs()
    u = lambda lim: float(rng.uniform(-lim, lim))  # noqa: E731
    specs["q_pump_m3_per_s"] = replace(specs["q_pump_m3_per_s"], noise_rel=flow_class,
                                       gain=1.0 + u(flow_class))
    for name in ("p_pump_pa", "p_cyl_pa"):
        specs[name] = replace(specs[name], bias=u(0.25e5))
    specs["tq_shaft_nm"] = replace(specs["tq_shaft_nm"], gain=1.0 + u(0.005))
    specs["t_oil_c"] = replace(specs["t_oil_c"], bias=u(0.1))
    specs["x_m"] = replace(specs["x_m"], bias=u(0.2e-3))
    # the scenario's own draws come from another stream, so the plant is the same in every kind
    krng = np.random.default_rng([seed, 0x5CE, _KIND_CODE[kind]])
    dur = float(duration_s if duration_s is not None else DURATION_S[kind])
    doc: dict[str, Any] = {
        "description": f"family plant {seed} ({circuit}), {kind}",
        "duration_s": dur, "initial_temp_c": t0,
        "phase": _phases(cycle, lift_cmd, circuit),
        "params": {"valve": {"area_max_m2": area},
                   "fluid": {"bulk_modulus_pa": beta},
                   "pump": {"line_volume_m3": v_line},
                   "cylinder": {"dead_volume_m3": v_dead},
                   "load": {"mass_kg": payload}},
        "fault": [], "sensor_fault": [],
    }
    step = 0.0
    if kind == "healthy":
        # ten minutes, payload changing every few cycles, oil warming 10-20 K
        doc["payload_schedule_kg"] = [float(m) for m in krng.uniform(300.0, 900.0, 4)
                                      for _ in range(3)]
        doc["params"]["thermal"] = {"heat_capacity_j_per_k": float(krng.uniform(150e3, 300e3))}
        doc["initial_temp_c"] = float(krng.uniform(30.0, 38.0))
    elif kind == "warm-up":
        doc["initial_temp_c"] = 30.0
        doc["ambient_c"] = 25.0
        doc["params"]["thermal"] = {"heat_capacity_j_per_k": float(krng.uniform(120e3, 200e3))}
    elif kind == "payload":
        doc["payload_schedule_kg"] = [float(m) for m in krng.uniform(300.0, 900.0, 5)]
    elif kind == "seal-step":
        doc["fault"] = [{"kind": "seal_wear", "at_s": 60.0, "ramp_s": 0.0, "to": 20.0}]
    elif kind == "seal-wear":
        doc["fault"] = [{"kind": "seal_wear", "at_s": 40.0, "ramp_s": 200.0, "to": 50.0}]
    elif kind == "pump-wear":
        # C_p rising until eta_v at the lift pressure has fallen by about 10 points
        doc["fault"] = [{"kind": "pump_wear", "at_s": 60.0, "ramp_s": 270.0,
                         "to": float(krng.uniform(2.4, 2.8))}]
    elif kind == "meter-drift":
        step = float(krng.uniform(0.05, 0.10)) * (1.0 if krng.random() < 0.5 else -1.0)
        doc["sensor_fault"] = [{"kind": "gain_drift", "sensor": "q_pump", "start_s": 100.0,
                                "duration_s": 1e6, "magnitude_pct": 100.0 * step,
                                "ramp_s": float(krng.uniform(0.0, 20.0))}]
    elif kind == "sensor-faults":
        doc["sensor_fault"] = [dict(f) for f in SENSOR_FAULTS]
    if not doc["fault"]:
        del doc["fault"]
    if not doc["sensor_fault"]:
        del doc["sensor_fault"]
    sc = scenario_from_dict(doc, f"family {kind} #{seed}", name=f"family-{kind}-{seed}")
    return Member(kind, seed, circuit, near, sc, specs, flow_class, step, dur)


__all__ = ["KINDS", "CIRCUITS", "DURATION_S", "Member", "draw"]
