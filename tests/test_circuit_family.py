"""The twin on circuits it has never seen (issue 10): a few plants of the family, short runs.

The full family (>= 30 plants per scenario, worst case) is ``benchmarks/circuit_family.py``;
these are the same checks on one plant of each kind of circuit that matters, through the bench,
the DBC frames and the decoder, with the twin's one default configuration.
"""

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from hydrotwin.adapters.rig.evaluation import (Graded, coverage, healthy_errors, loaded_mask,
                                               map_eta_o, payload_error, run_graded, run_member)
from hydrotwin.adapters.rig.scenario_files import load_builtin
from hydrotwin.twin.actuator import TwinConfig
from hydrotwin.twin.plant.family import KINDS, draw
from hydrotwin.twin.plant.scenario import parse_scenario
from hydrotwin.twin.plant.sensor_faults import faults_of
from hydrotwin.twin.plant.sensors import SensorModel, default_specs
from hydrotwin.twin.sample import SENSORS

CONFIGS = Path(__file__).resolve().parents[1] / "configs"

pytestmark = pytest.mark.slow

# plants of the family by circuit (family.draw is seeded: these never change)
PAPER_BELOW = 3  # the paper's circuit, no unloading, lift ~140 bar with the relief shut
PAPER_NEAR = 4  # the paper's circuit lifting against an open relief: nothing separates
UNLOADING_NEAR = 2  # unloading at idle, lift near the relief (our bench's kind)
PAPER_LATE_LIFT = 6  # the paper's circuit; its seal fails in a hold, 13 s before the next lift
OPEN_CENTRE_NEAR = 1

ALARMS = ("leakage", "efficiency", "over_temperature", "over_pressure", "sensor_fault", "stale")


def raised(g, kinds=ALARMS):
    return [e for e in g.events if e.state == "raised" and e.kind in kinds]


def test_family_plants_are_data():
    a, b = draw("healthy", PAPER_BELOW), draw("pump-wear", PAPER_BELOW)
    assert a.params == replace(b.params, load=a.params.load, thermal=a.params.thermal)
    assert a.specs == b.specs  # the same plant in every scenario kind
    paper = draw("healthy", PAPER_NEAR).scenario.phases
    assert not any(p.unload for p in paper)  # no unloading, closed centre
    oc = draw("healthy", OPEN_CENTRE_NEAR).scenario.phases
    assert all(p.unload for p in oc if p.kind in ("hold", "idle"))
    assert not draw("healthy", PAPER_NEAR).separable and draw("healthy", PAPER_BELOW).separable
    for kind in KINDS:
        assert draw(kind, 5).scenario.duration_s > 0


def test_gain_drift_sensor_fault():
    sc = parse_scenario("""
duration_s = 10
[[phase]]
kind = "hold"
duration_s = 10
[[sensor_fault]]
kind = "gain_drift"
sensor = "q_pump"
start_s = 2
duration_s = 100
magnitude_pct = -8
ramp_s = 4
""")
    (f,), _ = faults_of(sc)
    assert (f.kind, f.sensor, f.magnitude, f.ramp_s) == ("gain_drift", "q_pump_m3_per_s", -0.08, 4.0)
    specs = {k: replace(v, noise_abs=0.0, noise_rel=0.0) for k, v in default_specs().items()}
    model = SensorModel(specs, (f,))
    t = np.array([0.0, 4.0, 6.0, 9.0])
    truth = {k: np.full(4, 1.0 if k != "q_pump_m3_per_s" else 7e-4) for k in SENSORS}
    truth["t_s"] = t
    q = model.measure(truth)[0]["q_pump_m3_per_s"]
    assert q == pytest.approx(7e-4 * np.array([1.0, 0.96, 0.92, 0.92]))


def test_paper_circuit_meter_drift_is_a_flow_meter_event():
    m = draw("meter-drift", PAPER_BELOW, 140.0)
    g = run_member(m)
    assert not raised(g, ("efficiency",)), [e.as_dict() for e in raised(g)]
    meter = [e for e in raised(g, ("sensor_fault",)) if e.sensor == "q_pump"]
    assert meter and 100.0 <= meter[0].t <= 130.0, [e.as_dict() for e in raised(g)]
    assert "flow-meter drift" in meter[0].message
    j = -1
    assert abs(g.est["eta_v"][j] - g.truth["eta_v"][j]) < 0.01
    assert g.summary["flow_separation"] == "piston"
    assert abs(g.summary["flow_gain"] / g.summary["baseline_flow_gain"] - 1 - m.meter_step) < 0.01
    assert all(v >= 0.9 for v in coverage(g).values()), coverage(g)


def test_unloading_circuit_meter_drift_is_a_flow_meter_event():
    m = draw("meter-drift", UNLOADING_NEAR, 140.0)
    g = run_member(m)
    assert not raised(g, ("efficiency",)), [e.as_dict() for e in raised(g)]
    meter = [e for e in raised(g, ("sensor_fault",)) if e.sensor == "q_pump"]
    assert meter and 100.0 <= meter[0].t <= 130.0, [e.as_dict() for e in raised(g)]
    assert g.summary["flow_separation"] == "low_pressure"


def assert_departure_on_time(g, m):
    """The issue's pump-wear target: the efficiency departure raised no earlier than the truth
    1.5 points below the map, and within 30 s of 3 points."""
    deficit = map_eta_o(g, m.params) - g.truth["eta_v"] * g.truth["eta_m"]
    lm = loaded_mask(g, 0.0)
    t3 = float(g.t[np.flatnonzero(lm & (deficit > 0.03))[0]])
    t15 = float(g.t[np.flatnonzero(lm & (deficit > 0.015))[0]])
    t = g.first_raise("efficiency")
    assert t15 <= t <= t3 + 30.0, (t15, t, t3)


def test_paper_circuit_pump_wear_is_an_efficiency_departure():
    m = draw("pump-wear", PAPER_BELOW, 200.0)
    g = run_member(m)
    assert_departure_on_time(g, m)
    assert not raised(g, ("sensor_fault", "leakage")), [e.as_dict() for e in raised(g)]
    assert all(v >= 0.9 for v in coverage(g).values()), coverage(g)


def test_ambiguous_circuit_says_so_with_a_wide_sigma():
    m = draw("healthy", PAPER_NEAR, 60.0)
    g = run_member(m)
    assert not raised(g), [e.as_dict() for e in raised(g)]
    amb = [e for e in g.events if e.kind == "ambiguity"]
    assert amb and amb[0].state == "raised" and amb[0].severity == "info"
    assert g.summary["ambiguity"] == "flow_gain vs pump leakage"
    assert g.summary["flow_separation"] == "none"
    # eta_v known only to about the meter's class (1 %-class meter, ~7 % leakage at 180 bar)
    assert g.summary["eta_v_sigma"] > 0.003
    after = g.t > 30.0
    err = np.abs(g.est["eta_v"][after] - g.truth["eta_v"][after])
    assert np.mean(err <= 2 * g.est["eta_v_sigma"][after]) >= 0.9


def test_healthy_plant_no_event_and_honest_sigma():
    m = draw("healthy", OPEN_CENTRE_NEAR, 120.0)
    g = run_member(m)
    assert not raised(g), [e.as_dict() for e in raised(g)]
    err = healthy_errors(g)
    assert err["eta_v"] < 0.01 and err["eta_m"] < 0.01, err
    assert payload_error(g) < 0.05
    cov = coverage(g)
    assert all(v >= 0.9 for v in cov.values()), cov
    s = g.summary
    for k in ("eta_v_sigma", "eta_m_sigma", "eta_o_sigma", "payload_sigma_kg", "leak_coeff_40c_sigma"):
        assert s[k] is not None and s[k] > 0, k
    assert s["ambiguity"] is None


def test_seal_step_on_the_paper_circuit():
    m = draw("seal-step", PAPER_BELOW, 100.0)
    g = run_member(m)
    t = g.first_raise("leakage", "alarm")
    assert 60.0 <= t <= 70.0, t
    j = np.searchsorted(g.t, 90.0)
    assert abs(g.est["leak_coeff_40c"][j] / g.truth["leak_coeff_40c_m3_per_s_pa"][j] - 1) < 0.25


def test_unobservable_eta_v_is_null():
    # our bench lifts against an open relief: with the flow meter gone nothing measures the
    # pump's leakage, so after unknown_after_s eta_v (and eta_o) are unknown, not 1.000
    sc = load_builtin("nominal")
    sc = replace(sc, extra={"sensor_fault": [{"kind": "dropout", "sensor": "q_pump",
                                              "start_s": 20.0, "duration_s": 100.0}]})
    g = run_graded(sc, seed=2, duration_s=70.0)
    s = g.summary
    assert s["eta_v"] is None and s["eta_o"] is None, s
    assert s["eta_m"] is not None and math.isfinite(s["eta_m"])
    assert np.all(np.isnan(g.est["eta_v"][g.t > 55.0]))
    assert np.all(np.isfinite(g.est["eta_v"][(g.t > 5.0) & (g.t < 20.0)]))


def test_seal_step_between_lifts_goes_to_the_cylinder_not_the_pump_or_meter():
    """The seal fails as a hold ends; the lowering that follows is the first to see it (the
    piston comes down faster than the valve's orifice passes: ``Estimator._valve_witness``), then
    the next lift: the piston misses 6 % of the delivery while the meter reads as before. That
    is the cylinder's leak, not a worn pump plus a drifting meter. (Without the lowering the
    alarm waited for that lift, 13.5 s after the step.)"""
    m = draw("seal-step", PAPER_LATE_LIFT, 100.0)
    g = run_member(m)
    lift = 73.5  # the first lift after the step at 60 s (the duty cycle is 18.3 s)
    t = g.first_raise("leakage", "alarm")
    assert 60.0 <= t <= 64.0, t  # the lowering from 60.3 s to the bottom stop
    assert not raised(g, ("efficiency", "sensor_fault"))
    before = g.est["flow_gain"][np.searchsorted(g.t, 59.0)]
    # within the lift the filter may lean on the meter's gain for a second; by its end the
    # lift's verdict has put the flow where it went
    after = g.est["flow_gain"][g.t > lift + 3.5]
    assert np.max(np.abs(after / before - 1)) < 0.005
    cov = coverage(g)
    assert cov["eta_v"] >= 0.9 and cov["eta_o"] >= 0.9, cov
    j = np.searchsorted(g.t, 90.0)
    assert abs(g.est["leak_coeff_40c"][j] / g.truth["leak_coeff_40c_m3_per_s_pa"][j] - 1) < 0.25


def test_seal_step_in_a_lowering_against_an_open_relief():
    """A circuit lifting against an open relief, whose lowering ends on the bottom stop: one
    informative hold per 17 s cycle, and no lift that sees the cylinder. The seal fails while
    the piston comes down; the lowering itself says so (the alarm waited 14 s for the next hold
    before the lowering was a witness), and nothing is blamed on the pump or the meter."""
    m = draw("seal-step", UNLOADING_NEAR, 100.0)
    assert m.lift_near_relief
    g = run_member(m)
    t = g.first_raise("leakage", "alarm")
    assert 60.0 <= t <= 63.0, t
    assert not raised(g, ("efficiency", "sensor_fault"))
    assert all(e.t >= 60.0 for e in g.raised("leakage"))
    cov = coverage(g)
    assert cov["leak_40c"] >= 0.9 and cov["eta_v"] >= 0.9, cov
    j = np.searchsorted(g.t, 90.0)
    assert abs(g.est["leak_coeff_40c"][j] / g.truth["leak_coeff_40c_m3_per_s_pa"][j] - 1) < 0.25


def test_lowering_without_positions_is_no_witness():
    """Plant 4's position is flagged by the sender while the piston comes down (108 s): the
    filter's speed is then a prediction, so the lowering says nothing of the cylinder (taken as
    a witness it raised a 9.7x leakage warning on a healthy seal)."""
    g = run_member(draw("sensor-faults", 4))
    assert not raised(g, ("leakage", "efficiency")), [e.message for e in raised(g)]
    assert coverage(g)["leak_40c"] >= 0.9


def test_a_pressure_dropout_in_a_hold_is_no_evidence():
    """Plant 33's cap pressure is flagged by its sender for 2 s as the piston comes to rest on
    the bottom stop (45 s): no reading, no dp_A/dt. With the window of slopes kept over the
    dropout, every block of it took the lowering's old slope as a hold's, and C_t fell to a
    quarter of the truth with a sigma that excluded it for the next 30 s (coverage 77 %)."""
    g = run_member(draw("sensor-faults", 33))
    assert coverage(g)["leak_40c"] >= 0.9
    j = int(np.searchsorted(g.t, 50.0))
    ratio = g.est["leak_coeff_40c"][j] / g.truth["leak_coeff_40c_m3_per_s_pa"][j]
    assert abs(math.log(ratio)) <= 2 * g.est["leak_log_sigma"][j], ratio
    assert not raised(g, ("leakage", "efficiency"))


def test_a_position_dropout_onto_the_stop_is_no_payload_change():
    """Plant 140's position is flagged by its sender for 1 s (108 s) as the piston comes down
    onto the bottom stop at 173 mm/s. The prediction reached the stop with the position's sigma
    at 5 mm: pinning the speed to zero there moved the unmeasured position 18 mm up along its
    correlation with the speed, and the stop's taking the load then read through Eq. (3) as a
    payload of 0 kg +-12 (truth 644 kg), kept until the next lift: coverage 90.6 %."""
    g = run_member(draw("sensor-faults", 140))
    t = g.t - g.t[0]
    sel = (t > 107.0) & (t < 125.0)
    est, sig = g.est["payload_kg"][sel], g.est["payload_sigma_kg"][sel]
    truth = g.truth["payload_kg"][sel]
    assert np.all(np.abs(est - truth) <= 2 * sig), np.max(np.abs(est - truth) / sig)
    # through the dropout and on the stop, to the lift after it (119.6 s, where the load is
    # weighed anew with its variance re-opened)
    on = t[sel] < 119.0
    assert np.all(np.abs(est - truth)[on] <= 0.05 * truth[on])
    assert coverage(g)["payload"] >= 0.99
    assert not raised(g, ("leakage", "efficiency"))


def test_lost_position_frames_in_a_lift_are_no_payload_change():
    """Plant 3 loses 10 % of its motion frames for 5 s (122 s), through a lift at 270 mm/s. A
    block's position mean belongs to the mean time of the readings it got: taken as the block's
    mid-time's, three lost at one end put it 0.4 mm (30 sigma) off, the filter's speed swung
    +-40 mm/s block to block, and through the cap pressure's damping term the payload went
    12 % high with a sigma of 2 % (4 sigma off for 2.6 s). Left: the plant's 0.1-0.3 s beyond
    2 sigma at the end of every lift, lost frames or not (94, 110, 125, 140 s)."""
    g = run_member(draw("sensor-faults", 3))
    t = g.t - g.t[0]
    sel = (t > 122.0) & (t < 130.0)
    z = np.abs(g.est["payload_kg"][sel] - g.truth["payload_kg"][sel]) / g.est["payload_sigma_kg"][sel]
    assert np.mean(z > 2) * 8.0 <= 0.4, np.mean(z > 2) * 8.0  # seconds beyond 2 sigma
    assert np.max(z) < 3, np.max(z)
    assert coverage(g)["payload"] >= 0.99


def test_a_ringing_hold_is_not_a_settled_one():
    """Plant 64 lifts 897 kg on a lightly damped oil column: after the valve closes the piston
    rings at ~8 Hz, +-0.6 mm and +-7 bar, for the whole 1.7 s hold. Taken as a settled hold
    (tight kinematics, dp_A/dt from a line through a swinging pressure against the filter's speed
    of that instant), the swing became payload (+8 %) and creep, and C_t fell to 0.43 of the
    truth with a sigma that excluded it in every heavy cycle (coverage 84 %)."""
    g = run_member(draw("healthy", 64, 200.0))
    cov = coverage(g)
    assert cov["leak_40c"] >= 0.9 and cov["payload"] >= 0.99, cov
    heavy = (g.t > 125.0) & (g.t < 168.0)  # the 897 kg cycles
    ratio = g.est["leak_coeff_40c"][heavy] / g.truth["leak_coeff_40c_m3_per_s_pa"][heavy]
    assert np.median(np.abs(np.log(ratio))) < 0.2
    assert not raised(g)


def test_a_hold_that_rings_throughout_still_measures_the_seal():
    """Plant 33's only informative hold per cycle (the top one; the other rests on the bottom
    stop) rings for all of its 2.2 s. Skipping ringing holds left the opening period without a
    single hold, and the baseline was learned after the seal had failed (21.6x the truth: the
    20x step never alarmed). Over a whole window the trapped oil's content A_p x + V/beta p_A
    changes by the leak alone, so the window's mean speed from its positions, with its dp/dt,
    measures C_t through the swing."""
    g = run_member(draw("seal-step", 33))
    assert 0.5 < g.baseline / g.truth["leak_coeff_40c_m3_per_s_pa"][0] < 2.0, g.baseline
    t = g.first_raise("leakage", "alarm")
    assert 60.0 <= t <= 70.0, t
    assert coverage(g)["leak_40c"] >= 0.9


def test_a_piston_meeting_the_stop_in_a_hold_is_no_swing():
    """Plant 64's remedy must not see a swing where there is none: plant 26's piston creeps down
    through a mid-stroke hold onto the bottom stop (40.6 s), and as the stop takes the load the
    window's pressure bends away from its line. Taken as a ringing hold over the window, one
    block moved ln C_t by the whole log-step limit, and C_t sat at 0.52 of the truth with a
    sigma that excluded it for 8 s of every 79 s schedule (coverage 89 %). Near a stop a window
    that is no line is the contact, not a swing."""
    g = run_member(draw("payload", 26))
    assert coverage(g)["leak_40c"] >= 0.95, coverage(g)
    assert not raised(g)


def test_paper_circuit_meter_reading_low_is_the_meter_not_the_pump():
    """A meter drifting low between lifts looks like a wearing pump to the meter alone; the
    next lift's piston says the pump delivers as before."""
    m = draw("meter-drift", PAPER_LATE_LIFT, 160.0)
    assert m.meter_step < 0
    g = run_member(m)
    assert not raised(g, ("efficiency", "leakage"))
    meter = [e for e in raised(g, ("sensor_fault",)) if e.sensor == "q_pump"]
    assert meter and 100.0 <= meter[0].t <= 130.0, meter
    assert coverage(g)["eta_v"] >= 0.9


def _graded_step(lag_s: float, late_miss_s: float = 0.0) -> Graded:
    """A seal that fails 20x at 60 s, an estimate following it ``lag_s`` later with a sigma of
    10 % (log), and, from 80 s, ``late_miss_s`` of the estimate wrongly back at the old value."""
    t = np.arange(0.0, 120.0, 0.02) + 0.01
    ct_true = np.where(t < 60.0, 1e-12, 20e-12)
    ct_est = np.where(t < 60.0 + lag_s, 1e-12, 20e-12)
    ct_est[(t >= 80.0) & (t < 80.0 + late_miss_s)] = 1e-12
    one = np.ones_like(t)
    est = {"eta_v": 0.9 * one, "eta_v_sigma": 0.01 * one, "eta_m": 0.9 * one,
           "eta_m_sigma": 0.01 * one, "eta_o": 0.81 * one, "eta_o_sigma": 0.01 * one,
           "payload_kg": 500.0 * one, "payload_sigma_kg": 5.0 * one,
           "leak_coeff_40c": ct_est, "leak_log_sigma": 0.1 * one}
    truth = {"eta_v": 0.9 * one, "eta_m": 0.9 * one, "payload_kg": 500.0 * one,
             "leak_coeff_40c_m3_per_s_pa": ct_true}
    return Graded("seal-step", 0, t, est, truth)


def test_coverage_gives_a_seal_step_its_detection_time_and_no_more():
    """C_t's coverage leaves out the 10 s a step is given to be seen (the alarm target), as the
    payload's leaves out a load change's first 5 s: 7 s of lag over the 90 s after the baseline
    costs nothing, a lag past the 10 s counts block by block, and so does any miss later on."""
    strict = 1 - 7.0 / 90.0
    assert coverage(_graded_step(7.0))["leak_40c"] == 1.0
    assert coverage(_graded_step(7.0), after_step_s=0.0)["leak_40c"] == pytest.approx(strict, abs=1e-3)
    assert coverage(_graded_step(14.0))["leak_40c"] == pytest.approx(1 - 4.0 / 80.0, abs=1e-3)
    assert coverage(_graded_step(7.0, late_miss_s=9.0))["leak_40c"] == pytest.approx(1 - 9.0 / 80.0, abs=1e-3)
    # a wearing seal (10x over 400 s) is counted throughout
    g = _graded_step(0.0)
    g.truth["leak_coeff_40c_m3_per_s_pa"] = 1e-12 * 10 ** (g.t / 400.0)
    g.est["leak_coeff_40c"] = 1e-12 * 10 ** ((g.t - 30.0) / 400.0)  # 30 s behind: 16 % low
    assert coverage(g)["leak_40c"] == coverage(g, after_step_s=0.0)["leak_40c"]


def test_a_seal_step_on_the_bottom_stop_is_covered_once_seen():
    """Plant 7's step lands as the lowering reaches the bottom stop: with the load on the stop
    and no pressure in the cap nothing leaks that could be seen, until the next lift 7 s later,
    which alarms. Through those 7 s the truth is 20x the estimate; after them it is covered."""
    g = run_member(draw("seal-step", 7))
    t = g.first_raise("leakage", "alarm")
    assert 60.0 <= t <= 70.0, t
    assert coverage(g)["leak_40c"] >= 0.97, coverage(g)
    # the 7 s are there, left out: 7 of the 70 s after the baseline (0.906 counted)
    assert coverage(g, after_step_s=0.0)["leak_40c"] < 0.93


_TWIN = TwinConfig()
NO_LIFT_WITNESS = replace(_TWIN, estimator=replace(_TWIN.estimator, lift_witness=False))


def test_a_seal_step_on_the_bottom_stop_is_seen_by_the_lift_against_the_relief():
    """Plant 130 of the fifth draw (unloading valve, the lift against the open relief, a 16.5 s
    cycle): the seal fails as the lowering reaches the bottom stop. The piston then sits on the
    stop (no pressure in the cap: nothing leaks that could be seen), the idle unloads, and the
    lift runs against the relief, so the meter measures the relief's flow as well and the piston
    measures no delivery (Eq. 6 is blind). The valve's orifice still passes K sqrt(p_s - p_A)
    into the cap, K learned per command in the opening period, and the seal takes part of it
    past the piston: the lift sees it (``Estimator._valve_witness``). The alarm came 1.3 s after
    the valve closed, in the hold after that lift, 10.2 s after the step, before the lift was a
    witness; now within the lift, and the leak right within 10 % at the hold that follows.
    Nothing is blamed on the pump or the meter."""
    m = draw("seal-step", 130, 80.0)
    g = run_member(m)
    t, truth = g.t, g.truth
    assert np.all(truth["x_m"][(t > 60.6) & (t < 66.0)] < 1e-3)  # on the bottom stop
    lift = (t > 66.5) & (t < 68.4)
    assert np.all(truth["p_pump_pa"][lift] >= m.params.relief.crack_pa)  # the relief open
    opened = t[np.flatnonzero((t > 66.0) & (truth["valve_cmd"] > 0.0))[0]]
    closed = t[np.flatnonzero((t > opened) & (truth["valve_cmd"] == 0.0))[0]]
    alarm = g.first_raise("leakage", "alarm")
    assert opened < alarm < closed, (opened, alarm, closed)
    assert all(e.t >= 60.0 for e in g.raised("leakage"))
    assert not raised(g, ("efficiency", "sensor_fault"))
    i = np.searchsorted(t, closed + 2.0)
    assert abs(g.est["leak_coeff_40c"][i] / truth["leak_coeff_40c_m3_per_s_pa"][i] - 1) < 0.1
    assert coverage(g)["leak_40c"] >= 0.97, coverage(g)


def test_without_the_lift_witness_the_same_step_waits_for_the_hold():
    """The same plant with ``lift_witness = false``: the first block that sees the cylinder is
    the hold after the lift (the alarm within it, 1.5 s after the valve's closing: settling,
    the dp/dt window, C_t's jump in log steps, the debounce). So it is the lift that saw it
    above."""
    g = run_member(draw("seal-step", 130, 80.0), config=NO_LIFT_WITNESS)
    t, truth = g.t, g.truth
    closed = t[np.flatnonzero((t > 66.0) & (truth["valve_cmd"] == 0.0))[0]]
    reopened = t[np.flatnonzero((t > closed) & (truth["valve_cmd"] != 0.0))[0]]
    alarm = g.first_raise("leakage", "alarm")
    assert closed < alarm <= min(closed + 2.0, reopened), (closed, alarm, reopened)
    i = np.searchsorted(t, alarm + 0.5)
    assert abs(g.est["leak_coeff_40c"][i] / truth["leak_coeff_40c_m3_per_s_pa"][i] - 1) < 0.1


@pytest.mark.parametrize("kind", ["payload", "warm-up"])
def test_a_healthy_lift_against_the_relief_is_no_witness_of_a_seal(kind):
    """Plant 130 lifts against its open relief (the witness above is active there) while its
    payload changes (300-900 kg: p_A and so p_s - p_A move) or its oil warms: the orifice law
    holds, the witness never fires, and the estimates are those of the twin without it."""
    m = draw(kind, 130, 120.0)
    g = run_member(m)
    off = run_member(m, config=NO_LIFT_WITNESS)
    assert not raised(g), [e.message for e in raised(g)]
    assert np.array_equal(g.est["leak_coeff_40c"], off.est["leak_coeff_40c"])


def test_at_a_machines_rates_a_payload_change_is_no_witness_of_a_seal():
    """Plant 1 (open centre, lifting against its open relief) through the example J1939 layout
    (positions and pressures at 100 Hz): at the first lift after its payload
    drops, the filter's speed (pulled by the cap pressure's force balance until the payload
    state follows) was 14 % low for the whole lift, and the lift witness took the healthy
    lift for a piston rising on less than the orifice passes: a 39x leakage alarm at 138 s.
    The witness's speed is the positions' slope: no event, and C_t within its sigma."""
    m = draw("healthy", OPEN_CENTRE_NEAR, 150.0)
    g = _through_the_j1939_example(m)
    assert g.period_s == pytest.approx(0.01)  # the machine's rate, not the contract's
    assert not raised(g), [e.message for e in raised(g)]
    assert coverage(g)["leak_40c"] >= 0.97, coverage(g)


def _through_the_j1939_example(m, config=None):
    from hydrotwin.adapters.can.machine import load_machine
    from hydrotwin.adapters.rig.machine_evaluation import run_graded_machine
    return run_graded_machine(m.scenario, load_machine(CONFIGS / "example-j1939.toml"), seed=m.seed,
                              specs=m.specs, duration_s=m.duration_s, config=config)


def test_at_a_machines_rates_a_new_load_is_weighed_as_the_piston_leaves_the_stop():
    """Plant 13's payload changes on the bottom stop, where the stop takes the load. Off the
    stop at 100 Hz, with the payload's variance that of a slow random walk, the cap pressure's
    change went to the acceleration state (the positions pulling it back each block, the
    pressure pushing it again) and the payload crawled up over the lift, many sigma off (in
    100 ms blocks: 35 kg a block for a whole 2 s lift on plant 9, coverage 76 %). Leaving a
    stop re-opens the payload's variance: the new load is weighed as the lift begins."""
    m = draw("payload", 13)
    g = _through_the_j1939_example(m)
    assert coverage(g)["payload"] >= 0.99, coverage(g)
    assert payload_error(g) <= 0.02
    off = _through_the_j1939_example(m, replace(_TWIN, estimator=replace(_TWIN.estimator, payload_reopen_off_stop=False)))
    assert coverage(off)["payload"] < 0.95  # 0.938


def test_at_a_machines_rates_a_short_hold_still_teaches_the_baseline():
    """Plant 16's holds last 0.91 s. In 100 ms blocks the dp/dt window of at least four blocks
    spans 0.4 s, and with 0.3 s of settling no block of a hold was left: no leakage baseline,
    and its 20x seal step was never alarmed. Blocks at a machine's rate are no longer than the
    window's quarter (50 ms at 100 Hz): the step is alarmed within 10 s, never before."""
    m = draw("seal-step", 16)
    g = _through_the_j1939_example(m)
    assert g.period_s == pytest.approx(0.01)
    assert math.isfinite(g.baseline)
    t = g.first_raise("leakage", "alarm")
    assert 60.0 <= t <= 70.0 and all(e.t >= 60.0 for e in raised(g)), [e.message for e in raised(g)]


def test_at_a_machines_rates_the_holds_follow_a_wearing_seal():
    """Plant 2's seal wears from 40 s; it has one informative hold per 17 s cycle. At 100 Hz a
    block's position says less about the speed than at 1 kHz, and with the filter's speed in
    Eq. (5) its variance dwarfed the leak flow (40 times C_t's part of the innovation in 100 ms
    blocks): a hold's continuity readings moved v more than C_t, and C_t lagged the wear by
    3-5x with a sigma that claimed better (coverage 84 %). The hold's speed is its positions'
    slope over the dp/dt window: each hold takes C_t to the wear."""
    m = draw("seal-wear", 2)
    g = _through_the_j1939_example(m)
    assert coverage(g)["leak_40c"] >= 0.92, coverage(g)
    off = _through_the_j1939_example(m, replace(_TWIN, estimator=replace(_TWIN.estimator, speed_from_positions=False)))
    assert coverage(off)["leak_40c"] < 0.88  # 0.844


def test_a_meter_step_is_the_meters_within_the_lift_that_sees_it():
    """Plant 17's meter steps 6.6 % low at 100 s, just before a lift. The lift pins the pump's
    delivery through the piston, and the meter's gain is held there (so that a worn pump shows
    on both and goes to the pump): the meter then disagreed by 3-5 sigma, below the gate, block
    after block, and C_p took what the gain could not. At the top stop, the relief open, the
    meter's remaining 3.6 % went to the pump: eta_v 2 points low with a sigma of 0.4 point for
    13 s, until the next lift (coverage 91 %). A run of readings beyond 2 sigma on one side is
    a persistent disagreement like one beyond the gate: the gain re-opens within the lift."""
    m = draw("meter-drift", 17)
    g = run_member(m)
    after = (g.t > 102.0) & (g.t < 116.0)
    err = np.abs(g.est["eta_v"][after] - g.truth["eta_v"][after])
    assert np.all(err <= 2 * g.est["eta_v_sigma"][after]), err.max()
    assert coverage(g)["eta_v"] >= 0.97, coverage(g)
    meter = [e for e in raised(g, ("sensor_fault",)) if e.sensor == "q_pump"]
    assert meter and 100.0 <= meter[0].t <= 110.0 and not raised(g, ("efficiency",))
    i, j = np.searchsorted(g.t, [99.0, 103.0])  # the gain has the step once the lift is over
    assert abs(g.est["flow_gain"][j] / g.est["flow_gain"][i] - 1 - m.meter_step) < 0.015


def test_the_meters_gain_is_learned_at_the_first_separation_not_taken_as_known_before():
    """Plant 96 (unloading at idle, lift well below the relief) starts with the filter: its
    1 %-class meter reads 1 % low, and for the 0.7 s before the first lift's Eq. (6) nothing
    separates the meter's gain from the pump's leakage. The meter's readings then pinned C_p
    with the gain taken as known (its column of H zeroed), so C_p's variance lost the gain's
    share; when the piston came to separate them, C_p was the one already pinned and the meter
    "measured" the gain at 1.000 instead: eta_v 1.1 points low with a sigma of 0.33 point for
    the 14 s until the first idle, and a false efficiency departure (eta_o 80.3 % against the
    map's 83.4 % at 184 bar, 31 C). The gain is a consider parameter there: not learned, its
    uncertainty kept in the estimate's actual covariance, which becomes the filter's at the
    separation, so that the gain is learned with C_p moving with it."""
    m = draw("warm-up", 96, 40.0)
    g = run_member(m)
    assert not raised(g), [e.as_dict() for e in raised(g)]
    sep = (g.t > 1.0) & (g.t < 14.0)  # after the first lift's Eq. (6), before the first idle
    err = np.abs(g.est["eta_v"][sep] - g.truth["eta_v"][sep])
    assert np.all(err <= 2 * g.est["eta_v_sigma"][sep]), (err.max(), g.est["eta_v_sigma"][sep].min())
    assert err.max() < 0.005  # was 1.1 points
    gain = m.specs["q_pump_m3_per_s"].gain
    assert abs(g.est["flow_gain"][np.searchsorted(g.t, 2.0)] - gain) < 0.002


def test_a_meter_ramping_between_idles_widens_eta_v_until_the_next_idle():
    """Plant 115 (unloading at idle, lift against an open relief: only the idles, every 15 s,
    tell the meter's gain from the pump's leakage) has its meter ramp 9.4 % low from 100 s.
    Between two idles the gain follows at its tracking rate and the rest of the ramp goes to
    C_p: eta_v was 0.8-5.5 points low with a sigma of 0.2-0.4 point for 18 s (coverage 88 %).
    C_p's move since the piston or an idle last pinned the gain is of two causes, as it is on a
    circuit where nothing ever does: it is in eta_v's sigma (``eta_v_cause_sigma``) until the
    next idle says which."""
    m = draw("meter-drift", 115)
    g = run_member(m)
    ramp = (g.t > 100.0) & (g.t < 120.0)
    err = np.abs(g.est["eta_v"][ramp] - g.truth["eta_v"][ramp])
    assert err.max() > 0.005  # the ramp does reach C_p
    assert np.mean(err <= 2 * g.est["eta_v_sigma"][ramp]) >= 0.95
    assert coverage(g)["eta_v"] >= 0.97, coverage(g)
    assert not raised(g, ("efficiency",))
    meter = [e for e in raised(g, ("sensor_fault",)) if e.sensor == "q_pump"]
    assert meter and 100.0 <= meter[0].t <= 130.0
    # once the next idle has pinned the gain, the sigma is narrow again
    late = g.t > 125.0
    assert np.median(g.est["eta_v_sigma"][late]) < 0.005


@pytest.mark.parametrize("seed", [18, 34])
def test_where_nothing_separates_eta_v_is_within_the_meters_class(seed):
    """Plants 18 and 34 (the paper's circuit lifting against an open relief, a 0.5 %-class
    meter): nothing ever separates the meter's gain from the pump's leakage, so eta_v is worth
    the meter's class and no more. With one Schmidt (consider) covariance C_p's gain stayed large
    and C_p followed the meter from pressure to pressure: eta_v 0.53 and 0.61 point off (10 s
    running median) in 120 s, past the class. The estimate takes the gain as known and the
    actual covariance keeps its uncertainty: C_p averages the meter, within the class, and the
    sigma still spans it."""
    m = draw("healthy", seed, 120.0)
    assert not m.separable and m.flow_class == 0.005
    g = run_member(m)
    assert not raised(g), [e.as_dict() for e in raised(g)]
    assert g.summary["ambiguity"] == "flow_gain vs pump leakage"
    err = healthy_errors(g)["eta_v"]
    assert err <= m.flow_class, err
    assert coverage(g)["eta_v"] >= 0.97
    assert g.summary["eta_v_sigma"] >= m.flow_class  # known to the meter's class, and said so


# the paper's circuit lifting with the relief shut every 14 s (plant 17) or 18 s (plant 6), over
# the relief between lifts, where the meter's reading cannot tell the pump from the meter
PAPER_BELOW_WEAR, PAPER_BELOW_RAMP = 17, 6


def test_between_lifts_a_slow_change_is_the_pumps():
    """Between lifts the meter's reading goes to the pump's leakage, the gain taken as known (a
    consider state, its uncertainty in ``_Ph``); the next lift's piston gives the gain what was
    its. So eta_v follows a wearing pump between lifts. (With the gain following the meter
    between lifts, eta_v lagged by up to a cycle's wear: 0.55 point at the 95th percentile, and
    the departure came 34.5 s after 3 points.)"""
    m = draw("pump-wear", PAPER_BELOW_WEAR, 200.0)
    g = run_member(m)
    assert_departure_on_time(g, m)
    relief = (g.t > 60.0) & (g.truth["p_pump_pa"] > 170e5) & np.isfinite(g.est["eta_v"])
    err = g.est["eta_v"][relief] - g.truth["eta_v"][relief]
    assert np.percentile(err, 95) < 0.0025, np.percentile(err, 95)
    assert not raised(g, ("sensor_fault", "leakage")), [e.as_dict() for e in raised(g)]
    assert all(v >= 0.9 for v in coverage(g).values()), coverage(g)


def test_between_lifts_a_fast_change_is_the_meters():
    """A meter ramping 6.8 % low between lifts moves C_p faster than a pump wears (its random
    walk): the move is handed to the gain (``_fast_move``) before the next lift confirms it, so
    no efficiency departure, and the meter's event comes within 30 s."""
    m = draw("meter-drift", PAPER_BELOW_RAMP, 140.0)
    g = run_member(m)
    assert not raised(g, ("efficiency",)), [e.as_dict() for e in raised(g)]
    meter = [e for e in raised(g, ("sensor_fault",)) if e.sensor == "q_pump"]
    assert meter and 100.0 <= meter[0].t <= 130.0, [e.as_dict() for e in raised(g)]
    assert all(v >= 0.9 for v in coverage(g).values()), coverage(g)


# an unloading valve, lifting against an open relief: only the idles separate the meter's gain
UNLOADING_NEAR_RAMP = 76


def test_after_a_hand_off_the_next_idle_still_sees_the_meter_move():
    """A meter ramping 6.5 % low is handed to the gain twice before an idle. Each hand-off puts
    C_p back with its variance as at the separation: the variance it took from the meter's
    readings since is the meter's. (Left in C_p, the idle's separation kept it, the gate of the
    next move was 90 times wider, the ramp's next move went to the pump unseen, and eta_o fell
    3.5 points below the map: a false efficiency departure.)"""
    m = draw("meter-drift", UNLOADING_NEAR_RAMP, 140.0)
    g = run_member(m)
    assert not raised(g, ("efficiency",)), [e.as_dict() for e in raised(g)]
    meter = [e for e in raised(g, ("sensor_fault",)) if e.sensor == "q_pump"]
    assert meter and meter[0].t <= 100.0 + 30.0, [e.as_dict() for e in raised(g)]
    assert all(v >= 0.9 for v in coverage(g).values()), coverage(g)


@pytest.mark.parametrize("path, says", [("no-such.toml", "config file not found"),
                                        ("configs/uci-rig.toml", "no [can] table")])
def test_the_family_benchmark_refuses_a_bad_machine_in_one_line(path, says):
    import subprocess
    import sys
    root = Path(__file__).resolve().parents[1]
    r = subprocess.run([sys.executable, str(root / "benchmarks" / "circuit_family.py"), "--machine",
                        path, "--plants", "1"], capture_output=True, text=True, cwd=root, timeout=120)
    assert r.returncode == 2 and says in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
