"""The twin graded on bench truth: the accuracy table of issue #4 (and README).

Each scenario runs through the bench, the DBC frames and the decoder into the twin
(``hydrotwin.adapters.rig.evaluation``), with two seeds, one of them with biased sensors, so nothing here
is tuned to one noise draw or to perfect sensors.
"""

import math

import numpy as np
import pytest

from hydrotwin.adapters.rig.evaluation import (ALARM_KINDS, biased_specs, efficiency_errors, leak_ratio_truth,
                                 loaded_mask, map_eta_o, payload_error, run_graded)
from hydrotwin.twin.params import Params
from hydrotwin.adapters.rig.scenario_files import load_builtin
from hydrotwin.twin.plant.sensor_faults import faults_of

pytestmark = pytest.mark.slow

# a second bench: other noise, and sensors off by realistic biases and gain errors
# (the oil thermometer reads 0.05 C low: the zones are graded within 2 s of the true crossing and
# "only past 55 C", and the oil warms by about 0.04 C/s, so a thermometer reading high would
# trip early on any twin: the zones can only be as good as the thermometer)
BIASED = dict(bias={"p_cyl_pa": 0.4e5, "p_pump_pa": -0.5e5, "x_m": 0.2e-3, "tq_shaft_nm": 0.3,
                    "t_oil_c": -0.05},
              gain={"q_pump_m3_per_s": 1.005})
VARIANTS = {"seed1": (1, None), "seed7-biased": (7, BIASED)}


def graded(name, variant, duration_s=None):
    seed, spec = VARIANTS[variant]
    specs = biased_specs(**spec) if spec else None
    return run_graded(load_builtin(name), seed=seed, specs=specs, duration_s=duration_s)


def no_alarms(g, kinds):
    raised = [e.as_dict() for e in g.events if e.state == "raised" and e.kind in kinds]
    assert not raised, raised


@pytest.mark.xdist_group("accuracy-nominal")
@pytest.mark.parametrize("variant", list(VARIANTS))
def test_nominal(variant):
    g = graded("nominal", variant, 600.0)
    err = efficiency_errors(g)
    assert err["eta_v"] < 0.01 and err["eta_m"] < 0.01 and err["eta_o"] < 0.01, err
    assert payload_error(g) < 0.05
    no_alarms(g, ALARM_KINDS + ("sensor_fault", "stale"))
    assert np.all(np.isfinite(g.est["eta_o"][g.t > 5]))


@pytest.mark.xdist_group("accuracy-warm_up")
@pytest.mark.parametrize("variant", list(VARIANTS))
def test_warm_up(variant):
    g = graded("warm-up", variant, 680.0)
    no_alarms(g, ("leakage", "efficiency"))
    t55 = g.crossing("t_oil_c", 55.0)
    assert math.isfinite(t55), "the scenario must cross 55 C"
    warn = g.first_raise("over_temperature", "warning")
    assert t55 - 0.05 <= warn <= t55 + 2.0, (t55, warn)


@pytest.mark.xdist_group("accuracy-payload")
@pytest.mark.parametrize("variant", list(VARIANTS))
def test_payload(variant):
    g = graded("payload", variant)
    no_alarms(g, ("leakage",))
    assert payload_error(g) < 0.05
    # every payload of the schedule is tracked, not only the median
    tr = g.truth["payload_kg"]
    for kg in np.unique(tr):
        sel = (tr == kg) & (g.t > 20)
        if sel.sum() > 200:
            assert abs(np.median(g.est["payload_kg"][sel]) / kg - 1) < 0.05, kg


@pytest.mark.xdist_group("accuracy-seal_failure")
@pytest.mark.parametrize("variant", list(VARIANTS))
def test_seal_failure(variant):
    g = graded("seal-failure", variant)
    t_step = 60.0
    t_alarm = g.first_raise("leakage", "alarm")
    assert t_step <= t_alarm <= t_step + 10.0, t_alarm
    j = np.searchsorted(g.t, t_step + 30.0)
    est, tr = g.est["leak_coeff_40c"][j], g.truth["leak_coeff_40c_m3_per_s_pa"][j]
    assert abs(est / tr - 1) < 0.25, (est, tr)
    assert not [e for e in g.raised("leakage") if e.t < t_step]


def truth_crossings(g, *ratios: float) -> list[float]:
    """When the true leakage first exceeds each multiple of its healthy value (s)."""
    r = leak_ratio_truth(g)
    return [float(g.t[np.flatnonzero(r > k)[0]]) for k in ratios]


@pytest.mark.xdist_group("accuracy-seal_wear")
@pytest.mark.parametrize("variant", list(VARIANTS))
def test_seal_wear(variant):
    g = graded("seal-wear", variant, 240.0)
    t10, t5 = truth_crossings(g, 10.0, 5.0)
    t_alarm = g.first_raise("leakage", "alarm")
    assert t_alarm <= t10 + 10.0, (t_alarm, t10)
    assert t_alarm >= t5, (t_alarm, t5)


@pytest.mark.xdist_group("accuracy-pump_wear")
@pytest.mark.parametrize("variant", list(VARIANTS))
def test_pump_wear(variant):
    g = graded("pump-wear", variant, 420.0)
    p = load_builtin("pump-wear").params(Params())
    deficit = map_eta_o(g, p) - g.truth["eta_v"] * g.truth["eta_m"]
    loaded = loaded_mask(g, settle_s=0.0)
    t3 = float(g.t[np.flatnonzero(loaded & (deficit > 0.03))[0]])
    t15 = float(g.t[np.flatnonzero(loaded & (deficit > 0.015))[0]])
    t_alarm = g.first_raise("efficiency")
    assert t15 <= t_alarm <= t3 + 30.0, (t15, t_alarm, t3)
    no_alarms(g, ("leakage",))


@pytest.mark.xdist_group("accuracy-cooler_failure")
@pytest.mark.parametrize("variant", list(VARIANTS))
def test_cooler_failure(variant):
    g = graded("cooler-failure", variant, 620.0)
    for sev, level in (("warning", 55.0), ("alarm", 65.0)):
        tc = g.crossing("t_oil_c", level)
        assert math.isfinite(tc), f"the scenario must cross {level} C"
        tr = g.first_raise("over_temperature", sev)
        assert abs(tr - tc) <= 2.0, (sev, tc, tr)
    # eta follows the map (the plant is healthy): no efficiency alarm
    no_alarms(g, ("efficiency", "leakage"))


@pytest.mark.xdist_group("accuracy-sensor_faults")
@pytest.mark.parametrize("variant", list(VARIANTS))
def test_sensor_faults(variant):
    g = graded("sensor-faults", variant)
    no_alarms(g, ("leakage", "efficiency"))
    value_faults, _ = faults_of(load_builtin("sensor-faults"))
    labels = {"p_pump_pa": "p_pump", "p_cyl_pa": "p_cyl", "x_m": "x", "q_pump_m3_per_s": "q_pump",
              "t_oil_c": "t_oil", "tq_shaft_nm": "tq_shaft", "n_shaft_rad_per_s": "n_shaft",
              "p_tank_pa": "p_tank"}
    checked = 0
    for f in value_faults:
        if f.kind not in ("stuck", "dropout"):
            continue
        hits = [e.t for e in g.raised("sensor_fault") if e.sensor == labels[f.sensor]
                and f.start_s <= e.t <= f.start_s + 0.1]
        assert hits, (f, [e.as_dict() for e in g.raised("sensor_fault")])
        # recovered within 5 s after the fault ends
        sel = (g.t > f.end_s + 5.0) & (g.t < f.end_s + 8.0) & (g.est["loaded"] > 0.5)
        tv, tm = g.truth["eta_v"][sel], g.truth["eta_m"][sel]
        assert np.median(np.abs(g.est["eta_o"][sel] - tv * tm)) < 0.01, f
        j = np.searchsorted(g.t, f.end_s + 5.0)
        assert abs(g.est["payload_kg"][j] / g.truth["payload_kg"][j] - 1) < 0.05, f
        checked += 1
    assert checked >= 4
    for k in ("eta_v", "eta_m", "eta_o", "payload_kg", "leak_coeff_40c"):
        assert np.all(np.isfinite(g.est[k][g.t > 5])), k
