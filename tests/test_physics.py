"""Eqs. (1)-(9), (12) against the paper's correct numbers (NOTES.md) and hand algebra."""

import math

import numpy as np
import pytest

from hydrotwin.twin import physics as ph
from hydrotwin.twin.params import EfficiencyMap, Fluid, Params

P = Params()
A = math.pi * 0.06**2 / 4


def test_piston_area_and_chamber_volume():
    assert ph.piston_area(0.06) == pytest.approx(2.8274e-3, rel=1e-4)
    assert P.cylinder.swept_volume_m3 == pytest.approx(1.4137e-3, rel=1e-4)


def test_eq1_eq2_consistent_with_leakage():
    # Eq. (2) with the leakage term: a chamber whose inflow equals Eq. (1)'s demand holds pressure.
    q = ph.flow_continuity(A, 0.2, 1e-12, 18e5)
    assert ph.pressure_rate(1.5e9, 1e-3, q, A, 0.2, 1e-12, 18e5) == pytest.approx(0.0, abs=1e-6)
    # piston still, no leakage: the paper's 7.9e8 Pa/s with V_t = 1.42e-3
    assert ph.pressure_rate(1.5e9, 1.42e-3, 7.5e-4, A, 0.0) == pytest.approx(7.92e8, rel=1e-3)


def test_eq3_static_balance():
    dp = ph.static_load_pressure(500, 9.81, A)
    assert dp / 1e5 == pytest.approx(17.35, rel=1e-3)
    assert ph.acceleration(500, A, dp, 500 * 9.81, 1000, 0.0) == pytest.approx(0.0, abs=1e-9)
    v = 7.5e-4 / A
    assert ph.static_load_pressure(500, 9.81, A, 1000, v) / 1e5 == pytest.approx(18.29, abs=0.01)


def test_power_eqs_4_5_6():
    p_h = ph.hydraulic_power(7.5e-4, 180e5)
    assert p_h == pytest.approx(13500.0)
    assert ph.input_power(p_h, 0.93, 0.88) == pytest.approx(16495.6, rel=1e-4)
    assert ph.overall_efficiency(0.93, 0.88) == pytest.approx(0.8184)


def test_eq7_viscosity():
    assert ph.viscosity(40.0, 0.04, 0.02, 40.0) == pytest.approx(0.04)
    assert ph.viscosity(50.0, 0.04, 0.02, 40.0) == pytest.approx(0.04 * math.exp(-0.2))


@pytest.mark.parametrize("p_bar,t_c,eta_o", [(180, 40, 0.8184), (180, 50, 0.797),
                                             (180, 65, 0.760), (200, 40, 0.814)])
def test_offset_map_values_of_notes(p_bar, t_c, eta_o):
    _, _, eo = ph.efficiency_map(p_bar * 1e5, t_c, EfficiencyMap(), Fluid())
    assert eo == pytest.approx(eta_o, abs=0.0006)


def test_literal_map_is_selectable():
    _, _, eo = ph.efficiency_map(180e5, 40.0, EfficiencyMap(form="literal"), Fluid())
    assert eo == pytest.approx(0.719, abs=0.0005)


def test_map_clipped_and_vectorised():
    p = np.linspace(0, 250e5, 11)[:, None]
    t = np.linspace(0, 90, 7)[None, :]
    ev, em, eo = ph.efficiency_map(p, t, EfficiencyMap(), Fluid())
    assert ev.shape == (11, 7)
    for e in (ev, em, eo):
        assert np.all(e > 0) and np.all(e <= 1.0)
    # NOTES: eta_v exceeds 1 below about 26 C at low pressure -> clipped
    assert ev[0, 1] == 1.0


@pytest.mark.parametrize("form", ["offset", "literal"])
def test_scalar_overall_efficiency_is_the_map(form):
    # the monitor's per-block scalar path against the vectorised Eqs. (7)-(9), clipping included
    emap, fl = EfficiencyMap(form=form), Fluid()
    p = np.linspace(-50e5, 400e5, 19)
    t = np.linspace(-20, 120, 15)
    ev, _, want = ph.efficiency_map(p[:, None], t[None, :], emap, fl)
    got = np.array([[ph.overall_efficiency_at(float(a), float(b), emap, fl) for b in t] for a in p])
    assert np.any(ev == 1.0)  # the grid reaches the clip
    np.testing.assert_allclose(got, want, rtol=1e-14, atol=0)
    assert math.isnan(ph.overall_efficiency_at(math.nan, 40.0, emap, fl))


def test_map_falls_monotonically_with_p_and_t():
    p = np.linspace(100e5, 220e5, 25)
    t = np.linspace(30, 70, 17)  # below about 26 C eta_v clips at 1 at low pressure
    _, _, eo = ph.efficiency_map(p[:, None], t[None, :], EfficiencyMap(), Fluid())
    assert np.all(np.diff(eo, axis=0) < 0) and np.all(np.diff(eo, axis=1) < 0)
    # slope near the design point about -0.2 %-points per C (NOTES), not the paper's -0.05
    slope = (ph.efficiency_map(180e5, 41, EfficiencyMap(), Fluid())[2]
             - ph.efficiency_map(180e5, 39, EfficiencyMap(), Fluid())[2]) / 2
    assert slope * 100 == pytest.approx(-0.2, abs=0.05)


def test_loss_split_sums_and_shares():
    p_in = 16495.6
    f, leak = ph.loss_split(p_in, 0.93, 0.88)
    assert f + leak == pytest.approx(p_in * (1 - 0.93 * 0.88))
    assert f / 1e3 == pytest.approx(1.98, abs=0.005)
    assert leak / 1e3 == pytest.approx(1.02, abs=0.005)


def test_eq12_accumulator_as_written_is_negative():
    e = ph.accumulator_energy(160e5, 80e5, 2e-3, 1.4, 0.85)
    assert e / 1e3 == pytest.approx(-16.9, abs=0.05)
    assert ph.accumulator_energy(160e5, 160e5, 2e-3, 1.4, 0.85) == pytest.approx(0.0)


def test_orifice_turbulent_far_from_zero_and_smooth_at_zero():
    k = 0.61 * 6.38e-6 * math.sqrt(2 / 870)
    q = ph.orifice_flow(0.61, 6.38e-6, 161e5, 870, 1e5)
    assert q == pytest.approx(k * math.sqrt(161e5), rel=1e-3)
    # NOTES: A_v = 6.38 mm2 fully open drops 161 bar at 45 L/min
    assert q * 60e3 == pytest.approx(45.0, rel=0.01)
    dq = np.diff(ph.orifice_flow(0.61, 6.38e-6, np.linspace(-2e3, 2e3, 401), 870, 1e5))
    assert np.all(dq > 0)  # monotone through zero, no infinite slope
