"""The plant simulator against analytic steady states, scipy's Radau, and an energy balance."""

from __future__ import annotations

import math
import os
from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from hydrotwin.twin import physics
from hydrotwin.twin.params import Params
from hydrotwin.twin.plant.simulator import TRUTH_FIELDS, Plant, simulate
from hydrotwin.twin.plant.model import consts_from, model, rhs
from hydrotwin.twin.plant.scenario import parse_scenario, steady
from hydrotwin.adapters.rig.scenario_files import load_builtin

P = Params()
A = P.cylinder.area_m2
G = P.load.gravity_m_per_s2
BAR = 1e5
LPM = 1e-3 / 60.0


@pytest.fixture(scope="module")
def design():
    return simulate(P, load_builtin("design-point"))


@pytest.fixture(scope="module")
def cycle():
    sc = load_builtin("nominal")
    return sc, simulate(P, sc, sc.cycle_s)


def _analytic_lift():
    """Steady lift solved algebraically: pump - relief = valve flow = A v + C_t p_A,
    p_A = (m g + B v)/A (Eq. 3 with xddot = 0), orifice as physics.orifice_flow."""
    m, B = P.load.mass_kg, P.cylinder.damping_n_s_per_m
    rv, va, pu = P.relief, P.valve, P.pump
    ct, cp = P.cylinder.leak_coeff_m3_per_s_pa, pu.leak_coeff_m3_per_s_pa

    def relief(ps):
        z = (ps - rv.crack_pa) / rv.smoothing_pa
        return rv.full_flow_m3_per_s / rv.override_pa * rv.smoothing_pa * np.logaddexp(0.0, z)

    def v_of(ps):  # solve the chamber side for v given p_s
        def f(v):
            pa = (m * G + B * v) / A
            q = physics.orifice_flow(va.discharge_coeff, va.area_max_m2, ps - pa,
                                     P.fluid.density_kg_per_m3, va.laminar_dp_pa)
            return q - A * v - ct * pa
        return brentq(f, 0.0, 1.0)

    def g(ps):
        v = v_of(ps)
        pa = (m * G + B * v) / A
        return pu.theoretical_flow_m3_per_s - cp * ps - relief(ps) - (A * v + ct * pa)

    ps = brentq(g, 150 * BAR, 190 * BAR)
    v = v_of(ps)
    return ps, (m * G + B * v) / A, v


def test_design_point_steady_lift(design):
    r = design
    mid = (r["x_m"] > 0.15) & (r["x_m"] < 0.35)
    ps, pa, v = (r[k][mid].mean() for k in ("p_pump_pa", "p_cyl_pa", "v_m_per_s"))
    ps_a, pa_a, v_a = _analytic_lift()
    # against the algebraic steady state of the same circuit
    assert ps == pytest.approx(ps_a, abs=0.02 * BAR)
    assert pa == pytest.approx(pa_a, abs=0.005 * BAR)
    assert v == pytest.approx(v_a, rel=2e-4)
    # against NOTES.md (179.2 bar, 18.26-18.27 bar, 0.2637 m/s, 1.90 s)
    assert ps / BAR == pytest.approx(179.2, abs=0.3)
    assert pa / BAR == pytest.approx(18.27, abs=0.03)
    assert pa == pytest.approx((P.load.mass_kg * G + P.cylinder.damping_n_s_per_m * v) / A, rel=1e-4)
    assert v == pytest.approx(0.2637, rel=3e-3)
    t = r["t_s"]
    t_start = t[np.argmax(r["x_m"] > 0.0005)]
    t_top = t[np.argmax(r["x_m"] >= 0.4995)]
    assert P.cylinder.stroke_m / v == pytest.approx(1.90, abs=0.01)  # t_L = L / v
    assert 1.90 < t_top - t_start < 1.97  # plus the 150 ms valve ramp and the spool lag
    # pump at the map's reference efficiency: eta_v(179 bar) ~ 0.93, eta_m = 0.88 at 40 C
    assert r["eta_v"][mid].mean() == pytest.approx(0.930, abs=0.002)
    assert r["eta_m"][mid].mean() == pytest.approx(0.88, abs=1e-4)


def test_end_of_stroke_on_relief(design):
    r = design
    end = r["t_s"] > 2.7
    ps = r["p_pump_pa"][end]
    assert np.ptp(ps) < 0.01 * BAR  # settled
    assert ps.mean() / BAR == pytest.approx(184.5, abs=0.1)
    assert r["q_relief_m3_per_s"][end].mean() / LPM == pytest.approx(43.8, abs=0.1)
    assert np.abs(r["v_m_per_s"][end]).max() < 1e-4
    # flow balance: pump delivery = relief + cylinder leakage (piston stalled on the stop)
    q = r["q_pump_m3_per_s"][end] - r["q_relief_m3_per_s"][end] - r["q_cyl_leak_m3_per_s"][end]
    assert np.abs(q).max() < 1e-3 * LPM
    # all shaft power becomes heat
    assert r["p_heat_w"][end].mean() == pytest.approx(r["p_shaft_w"][end].mean(), rel=1e-3)


def test_truth_efficiencies_follow_the_map_and_leakage_law():
    sc = parse_scenario('duration_s = 2\ninitial_temp_c = 62\n[[phase]]\nkind = "lift"\n'
                        'duration_s = 2\n', "t.toml")
    r = simulate(P, sc)
    temp, ps = r["t_oil_c"], r["p_pump_pa"]
    _, eta_m, _ = physics.efficiency_map(ps, temp, P.efficiency, P.fluid)
    np.testing.assert_allclose(r["eta_m"], eta_m, rtol=1e-12)
    mu40 = physics.viscosity(40.0, P.fluid.viscosity_ref_pa_s, P.fluid.alpha_per_c, 40.0)
    mu = physics.viscosity(temp, P.fluid.viscosity_ref_pa_s, P.fluid.alpha_per_c, 40.0)
    np.testing.assert_allclose(r["pump_leak_coeff_m3_per_s_pa"], P.pump.leak_coeff_m3_per_s_pa * mu40 / mu, rtol=1e-12)
    np.testing.assert_allclose(r["leak_coeff_m3_per_s_pa"], P.cylinder.leak_coeff_m3_per_s_pa * mu40 / mu, rtol=1e-12)
    q_th = P.pump.displacement_m3_per_rev * P.pump.speed_rad_per_s / (2 * math.pi)
    np.testing.assert_allclose(r["eta_v"], r["q_pump_m3_per_s"] / q_th, rtol=1e-12)
    np.testing.assert_allclose(r["tq_shaft_nm"],
                               P.pump.displacement_m3_per_rev * ps / (2 * math.pi * eta_m), rtol=1e-12)
    assert r["eta_m"][-1] > 0.88  # thinner oil: less viscous friction (Eq. 9)


def test_orifice_matches_physics():
    c = consts_from(P)
    dp = np.linspace(-200e5, 200e5, 4001)
    from hydrotwin.twin.plant.model import _orifice
    ours = _orifice(c.kv, dp, c.d0sq)
    ref = physics.orifice_flow(P.valve.discharge_coeff, P.valve.area_max_m2, dp,
                               P.fluid.density_kg_per_m3, P.valve.laminar_dp_pa)
    np.testing.assert_allclose(ours, ref, rtol=1e-12, atol=1e-18)


def test_radau_over_a_full_nominal_cycle(cycle):
    """scipy's Radau (rtol 1e-8) on the shared right-hand side vs the 1 ms TR-BDF2 plant."""
    sc, r = cycle
    plant = Plant(P, sc)
    c, sched, amb = consts_from(plant.params), plant.schedule, plant.params.thermal.ambient_c

    def fun(t, y):
        i = sched.inputs(np.array([t]))
        u = (i.valve_cmd[0], i.unload_cmd[0], i.mass_kg[0], i.seal_factor[0],
             i.pump_wear_factor[0], i.cooler_factor[0], amb)
        return rhs(y, u, c)

    t_eval = r["t_s"]
    sol = solve_ivp(fun, (0.0, t_eval[-1]), plant.state(), method="Radau", t_eval=t_eval,
                    rtol=1e-8, atol=[1.0, 1.0, 1e-9, 1e-9, 1e-6, 1e-9, 1e-9], max_step=0.01)
    assert sol.success
    ref = sol.y
    assert np.abs(r["p_pump_pa"] - ref[0]).max() < 0.5 * BAR
    assert np.abs(r["p_cyl_pa"] - ref[1]).max() < 0.5 * BAR
    assert np.abs(r["x_m"] - ref[2]).max() < 0.1e-3
    assert np.abs(r["v_m_per_s"] - ref[3]).max() < 1e-3
    assert np.abs(r["t_oil_c"] - ref[4]).max() < 1e-3
    # the cycle really exercised the stiff parts: relief, top stop, bottom stop, unloading
    assert ref[0].max() > 184 * BAR and ref[2].max() > 0.5 and ref[2].min() < 0
    assert ref[0][t_eval > sc.cycle_s - 0.5].max() < 5 * BAR


def test_energy_balance_over_a_cycle(cycle):
    """Shaft energy = m g dx + kinetic + every loss + change of compressed-oil energy (< 1 %)."""
    sc, r = cycle
    t = r["t_s"]
    beta, vs, v0 = P.fluid.bulk_modulus_pa, P.pump.line_volume_m3, P.cylinder.dead_volume_m3
    ps, pa, x, v = r["p_pump_pa"], r["p_cyl_pa"], r["x_m"], r["v_m_per_s"]
    m = r["payload_kg"]
    q_th = r["q_pump_theoretical_m3_per_s"]

    def integral(p):
        return np.trapezoid(p, t)

    e_shaft = integral(r["tq_shaft_nm"] * r["n_shaft_rad_per_s"])
    terms = {
        "potential": m[0] * G * (x[-1] - x[0]),
        "kinetic": 0.5 * m[0] * (v[-1] ** 2 - v[0] ** 2),
        "pump_friction": integral(r["tq_shaft_nm"] * r["n_shaft_rad_per_s"] - q_th * ps),
        "pump_leak": integral(r["q_pump_leak_m3_per_s"] * ps),
        "relief": integral(r["q_relief_m3_per_s"] * ps),
        "unload": integral(r["q_unload_m3_per_s"] * ps),
        "throttling": integral(r["q_valve_in_m3_per_s"] * (ps - pa) + r["q_valve_out_m3_per_s"] * pa),
        "cyl_leak": integral(r["q_cyl_leak_m3_per_s"] * pa),
        "damping": integral(P.cylinder.damping_n_s_per_m * v * v),
        "end_stop": integral(-r["f_stop_n"] * v),
        "cavitation": integral(r["loss_cavitation_w"]),
    }
    e_oil = vs * ps ** 2 / (2 * beta) + (v0 + A * x) * pa ** 2 / (2 * beta)
    terms["stored_oil"] = e_oil[-1] - e_oil[0]
    total = sum(terms.values())
    assert total == pytest.approx(e_shaft, rel=0.01), terms
    assert e_shaft > 100e3 and terms["throttling"] > 0.1 * e_shaft and terms["relief"] > 0.4 * e_shaft
    # the lift's potential energy goes out again on the way down: a closed cycle
    assert abs(terms["potential"]) < 1.0


def test_energy_balance_terms_match_reported_heat(cycle):
    sc, r = cycle
    parts = sum(r[k] for k in TRUTH_FIELDS if k.startswith("loss_"))
    np.testing.assert_allclose(parts, r["p_heat_w"], rtol=1e-9, atol=1e-6)


def test_nominal_cycle_phases_and_unloading(cycle):
    sc, r = cycle
    t = r["t_s"]
    hold = (t > 3.0) & (t < 4.2)
    idle = (t > sc.cycle_s - 1.0)
    assert r["p_pump_pa"][hold].min() > 183 * BAR  # dead-headed on the relief while holding
    assert r["p_pump_pa"][idle].max() < 5 * BAR  # unloaded while idle
    assert r["x_m"][hold].min() > 0.499  # load held at the top
    assert np.all(np.isin(r["phase_code"], [0, 1, 2, 3]))
    # heat: mean around 14 kW over the cycle, cooler UA 650 W/K -> settles near 47 C
    heat = np.trapezoid(r["p_heat_w"], t) / t[-1]
    t_eq = P.thermal.ambient_c + heat / P.thermal.cooler_conductance_w_per_k
    assert 45.0 < t_eq < 50.0


def test_cavitation_floor_holds():
    """Slamming the valve shut while lowering fast: p_A stays near the floor, not far below."""
    sc = parse_scenario("""
duration_s = 4
initial_x_m = 0.45
[[phase]]
kind = "lower"
duration_s = 1.0
ramp_s = 0.0
[[phase]]
kind = "hold"
duration_s = 3.0
ramp_s = 0.0
[params.load]
mass_kg = 3000
""", "cav.toml")
    r = simulate(P, sc)
    floor = P.fluid.cavitation_floor_pa
    assert r["p_cyl_pa"].min() > floor - 0.1 * BAR
    assert r["p_pump_pa"].min() > floor - 0.1 * BAR


def test_cooler_failure_temperature_rises_monotonically():
    sc = load_builtin("cooler-failure")
    r = simulate(P, sc, 100.0)
    t, temp = r["t_s"], r["t_oil_c"]
    after = t >= 60.0
    assert np.all(np.diff(temp[after]) >= -1e-12)
    assert np.all(r["cooler_factor"][after] == 0.0) and np.all(r["cooler_factor"][t < 59.9] == 1.0)
    assert np.all(r["p_cooler_w"][after] == 0.0)
    # C dT/dt = heat once the cooler is gone
    rise = temp[-1] - temp[t >= 60.0][0]
    heat = np.trapezoid(r["p_heat_w"][after], t[after])
    assert rise * P.thermal.heat_capacity_j_per_k == pytest.approx(heat, rel=1e-3)


def test_seal_failure_step_visible_in_truth():
    r = simulate(P, load_builtin("seal-failure"), 62.0)
    t = r["t_s"]
    before, after = t < 59.999, t >= 60.0
    np.testing.assert_allclose(r["leak_coeff_40c_m3_per_s_pa"][before], 1e-12)
    np.testing.assert_allclose(r["leak_coeff_40c_m3_per_s_pa"][after], 20e-12)
    lk = r["leak_coeff_m3_per_s_pa"]
    ratio = lk[after][0] / lk[before][-1]
    assert ratio == pytest.approx(20.0, rel=1e-3)
    np.testing.assert_allclose(r["q_cyl_leak_m3_per_s"], lk * r["p_cyl_pa"], rtol=1e-12)


def test_pump_wear_ramp():
    """eta_v(180 bar) falls linearly in time; at the oil temperature the scenario reaches
    (about 44.6 C after 12 min) it ends at 0.83 (checked in full by the slow test)."""
    sc = load_builtin("pump-wear")
    p = replace(P, thermal=replace(P.thermal, heat_capacity_j_per_k=1e12))  # hold 40 C
    plant = Plant(p, sc)
    plant.run(60.0)
    assert plant.truth().eta_v_ref == pytest.approx(0.930, abs=1e-3)
    t = np.array([60.0, 210.0, 360.0, 510.0, 660.0, 700.0])
    wear = plant.schedule.inputs(t).pump_wear_factor
    lk = math.exp(P.fluid.alpha_per_c * (44.6 - 40.0))
    eta = 1.0 - p.pump.leak_coeff_m3_per_s_pa * wear * lk * 180e5 / p.pump.theoretical_flow_m3_per_s
    assert np.allclose(np.diff(wear[:5]), np.diff(wear[:5])[0]) and wear[5] == wear[4]
    assert eta[4] == pytest.approx(0.830, abs=2e-3)


def test_payload_schedule_changes_load_pressure():
    sc = load_builtin("payload")
    r = simulate(P, sc, 2 * sc.cycle_s)
    t = r["t_s"]
    for k, mass in enumerate(sc.payload_schedule_kg[:2]):
        lift = (r["cycle"] == k) & (r["phase_code"] == 0) & (r["x_m"] > 0.1) & (r["x_m"] < 0.3)
        assert np.all(r["payload_kg"][lift] == mass)
        v = r["v_m_per_s"][lift].mean()
        pa = r["p_cyl_pa"][lift].mean()
        assert pa == pytest.approx((mass * G + P.cylinder.damping_n_s_per_m * v) / A, rel=2e-3)
    assert t[-1] == pytest.approx(2 * sc.cycle_s)


def test_step_api_matches_simulate():
    sc = load_builtin("nominal")
    plant = Plant(P, sc)
    trs = [plant.step() for _ in range(300)]
    r = simulate(P, sc, 0.3)
    for name in TRUTH_FIELDS:
        if name == "phase":
            continue
        got = np.array([getattr(tr, name) for tr in trs], dtype=float)
        np.testing.assert_allclose(got, r[name][1:], rtol=1e-9, atol=1e-15, err_msg=name)
    assert trs[-1].phase == "lift" and trs[-1].t_s == pytest.approx(0.3)
    # run() continues from the same state
    more = plant.run(0.2)
    assert more["t_s"][0] == pytest.approx(0.301) and len(more["t_s"]) == 200


def test_rhs_and_vector_model_agree():
    """The scalar right-hand side and the vectorised truth model are one function."""
    c = consts_from(P)
    rng = np.random.default_rng(1)
    n = 50
    y = np.column_stack([rng.uniform(-1e5, 200e5, n), rng.uniform(-1e5, 200e5, n),
                         rng.uniform(-1e-3, 0.501, n), rng.uniform(-0.5, 0.5, n),
                         rng.uniform(10, 80, n), rng.uniform(-1, 1, n), rng.uniform(0, 1, n)])
    u = np.column_stack([rng.uniform(-1, 1, n), rng.uniform(0, 1, n), rng.uniform(100, 3000, n),
                         rng.uniform(1, 50, n), rng.uniform(1, 3, n), rng.uniform(0, 1, n),
                         np.full(n, 25.0)])
    from hydrotwin.twin.plant.model import _Array
    vec = model(tuple(y.T), tuple(u.T), c, _Array)["dy"]
    for i in range(n):
        np.testing.assert_allclose(rhs(y[i], u[i], c), [d[i] for d in vec], rtol=1e-12, atol=1e-9)


def test_steady_valve_scenario_helper():
    r = simulate(P, steady(valve_cmd=0.5, duration_s=1.0))
    assert r["spool_pos"][-1] == pytest.approx(0.5, abs=1e-3)


@pytest.mark.slow
@pytest.mark.skipif(not os.environ.get("HYDROTWIN_SLOW"), reason="set HYDROTWIN_SLOW=1 (minutes)")
def test_long_thermal_scenarios():
    r = simulate(P, load_builtin("cooler-failure"))
    assert r["t_oil_c"].max() > 70.0
    r = simulate(P, load_builtin("warm-up"))
    t = r["t_s"][np.argmax(r["t_oil_c"] > 55.0)]
    assert 480.0 < t < 720.0
    r = simulate(P, load_builtin("pump-wear"))
    assert r["eta_v_ref"][0] == pytest.approx(0.93, abs=1e-3)
    assert r["eta_v_ref"][-1] == pytest.approx(0.83, abs=5e-3)
