"""Scenario TOML parsing, schedules (duty cycles and faults as data), and ``hydrotwin simulate``."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from hydrotwin.adapters.cli.main import main
from hydrotwin.twin.params import ConfigError, Params
from hydrotwin.twin.plant.scenario import Schedule, parse_scenario
from hydrotwin.adapters.rig.scenario_files import builtin_text, load_builtin, names

REQUIRED = {"design-point", "nominal", "warm-up", "seal-wear", "seal-failure", "pump-wear",
            "cooler-failure", "payload", "sensor-faults"}

BASE = """
duration_s = 10
[[phase]]
kind = "lift"
duration_s = 2
"""


def test_builtins_parse_and_have_durations():
    assert REQUIRED <= set(names())
    for n in names():
        sc = load_builtin(n)
        assert sc.duration_s > 0 and sc.phases, n
        assert sc.name == n
        sc.params(Params())  # overrides valid


def _err(text: str, where: str = "bad.toml") -> str:
    with pytest.raises(ConfigError) as exc:
        parse_scenario(text, where)
    msg = str(exc.value)
    assert "\n" not in msg and where in msg
    return msg


@pytest.mark.parametrize("text, key", [
    (BASE + "colour = 3\n", "phase[0].colour"),
    ("colour = 3\n" + BASE, "colour"),
    (BASE + '[[fault]]\nkind = "seal_wear"\nto = 2\nwhen_s = 3\n', "fault[0].when_s"),
    (BASE + "[params.thermal]\nbogus_c = 3\n", "thermal.bogus_c"),
    (BASE + "[params.nosuch]\nx_m = 3\n", "nosuch"),
])
def test_unknown_key_is_one_line_naming_key_and_file(text, key):
    msg = _err(text)
    assert key in msg and ("unknown" in msg)


@pytest.mark.parametrize("text, fragment", [
    ("duration = 3\n[[phase]]\nkind='lift'\nduration_s=1\n", "missing unit"),
    ("duration_kg = 3\n[[phase]]\nkind='lift'\nduration_s=1\n", "expected a time"),
    ("[[phase]]\nkind='lift'\nduration_s=1\n", "duration_s: missing"),
    ("duration_s = 3\n", "at least one phase"),
    ("duration_s = 3\n[[phase]]\nkind='jump'\nduration_s=1\n", "kind: must be one of"),
    ("duration_s = 3\n[[phase]]\nkind='lift'\nduration_s=-1\n", "must be positive"),
    ("duration_s = 3\n[[phase]]\nkind='hold'\nduration_s=1\nvalve=0.5\n", "keeps the valve closed"),
    ("duration_s = 3\n[[phase]]\nkind='lift'\nduration_s=1\nvalve=1.5\n", "0..1"),
    (BASE + "[[fault]]\nkind='cooler'\nto=2\n", "in 0..1"),
    (BASE + "[[fault]]\nkind='payload'\nto=2\n", "to_kg"),
    (BASE + "[[fault]]\nkind='seal_wear'\nto_kg=2\n", "only payload"),
    (BASE + "[[fault]]\nkind='seal_wear'\n", "to: missing"),
    ("duration_s = 'long'\n[[phase]]\nkind='lift'\nduration_s=1\n", "expected a number"),
    ("duration_s = = 3\n", "invalid TOML"),
    ("initial_x_m = 0.9\n" + BASE, "within the stroke"),
])
def test_bad_scenarios_are_one_line_errors(text, fragment):
    assert fragment in _err(text)


def test_unknown_top_level_tables_are_kept_in_extra():
    sc = parse_scenario(BASE + """
[[sensor_fault]]
sensor = "p_pump"
kind = "stuck"
at_s = 3
[[sensor_fault]]
sensor = "x"
kind = "dropout"
[bench]
seed = 7
""", "sf.toml")
    assert sc.extra["sensor_fault"][0] == {"sensor": "p_pump", "kind": "stuck", "at_s": 3}
    assert len(sc.extra["sensor_fault"]) == 2 and sc.extra["bench"] == {"seed": 7}
    assert "phase" not in sc.extra and "params" not in sc.extra
    sf = load_builtin("sensor-faults")
    assert isinstance(sf.extra.get("sensor_fault", []), list) and not sf.faults  # healthy plant


def test_units_and_overrides():
    sc = parse_scenario("""
duration_min = 2
initial_temp_c = 25
ambient_c = 15
[[phase]]
kind = "lift"
duration_ms = 2200
valve_pct = 50
ramp_ms = 100
[params.thermal]
heat_capacity_kj_per_k = 200
""", "u.toml")
    assert sc.duration_s == 120.0
    ph = sc.phases[0]
    assert ph.duration_s == pytest.approx(2.2) and ph.valve_cmd == 0.5 and ph.ramp_s == pytest.approx(0.1)
    p = sc.params(Params())
    assert p.thermal.heat_capacity_j_per_k == 200e3
    assert p.thermal.initial_c == 25 and p.thermal.ambient_c == 15


def test_schedule_cycles_ramps_and_unloading():
    # nominal: lift 0-2.2, hold 2.2-4.2, lower 4.2-7.2, hold 7.2-9.2, lower 9.2-12.7,
    # idle 12.7-14.7 (pump unloaded), then again
    sc = load_builtin("nominal")
    s = Schedule(sc, 500.0)
    t = np.array([0.0, 0.075, 0.15, 1.0, 2.2 + 0.075, 3.0, 4.2 + 0.15, 8.0, 10.0, 13.0, 14.69,
                  14.7 + 0.075, 14.7 * 3 + 1.0])
    i = s.inputs(t)
    np.testing.assert_allclose(i.valve_cmd, [0, 0.5, 1, 1, 0.5, 0, -1, 0, -1, 0, 0, 0.5, 1],
                               atol=1e-9)
    np.testing.assert_array_equal(i.unload_cmd, [0, 0, 0, 0, 0, 0, 0, 0, 0, 1, 1, 0, 0])
    np.testing.assert_array_equal(i.phase_code, [0, 0, 0, 0, 1, 1, 2, 1, 2, 3, 3, 0, 0])
    np.testing.assert_array_equal(i.cycle_index, [0] * 11 + [1, 3])


def test_schedule_without_repeat_holds_last_phase():
    s = Schedule(load_builtin("design-point"), 500.0)
    i = s.inputs(np.array([2.9, 10.0, 100.0]))
    assert np.all(i.valve_cmd == 1.0) and np.all(i.cycle_index == 0)


def test_fault_steps_and_ramps_compose():
    sc = parse_scenario(BASE + """
[[fault]]
kind = "seal_wear"
at_s = 10
ramp_s = 10
to = 5
[[fault]]
kind = "seal_wear"
at_s = 30
to = 1
[[fault]]
kind = "cooler"
at_s = 5
ramp_s = 5
to = 0.2
[[fault]]
kind = "payload"
at_s = 4
to_kg = 900
""", "f.toml")
    s = Schedule(sc, 500.0)
    t = np.array([0.0, 9.99, 15.0, 20.0, 29.0, 30.0, 40.0])
    i = s.inputs(t)
    np.testing.assert_allclose(i.seal_factor, [1, 1, 3, 5, 5, 1, 1])
    np.testing.assert_allclose(i.cooler_factor, [1, 1 - 0.8 * 4.99 / 5, 0.2, 0.2, 0.2, 0.2, 0.2])
    np.testing.assert_allclose(i.mass_kg, [500, 900, 900, 900, 900, 900, 900])
    np.testing.assert_allclose(i.pump_wear_factor, 1.0)


def test_payload_schedule_by_cycle():
    sc = load_builtin("payload")
    s = Schedule(sc, 500.0)
    c = sc.cycle_s
    i = s.inputs(np.array([0.5, c + 0.5, 2 * c + 0.5, 6 * c + 0.5]))
    np.testing.assert_allclose(i.mass_kg, [500, 800, 300, 500])


def test_builtin_text_unknown_name():
    with pytest.raises(ConfigError, match="known: .*nominal"):
        builtin_text("nope")


def _read_csv(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_cli_simulate_writes_truth_csv(tmp_path, capsys):
    out = tmp_path / "run.csv"
    assert main(["simulate", "--scenario", "design-point", "--duration", "0.5", "--out", str(out)]) == 0
    rows = _read_csv(out)
    assert len(rows) == 501
    for col in ("t_s", "x_m", "v_m_per_s", "p_pump_bar", "p_cyl_bar", "q_pump_lpm", "t_oil_c",
                "leak_coeff_m3_per_s_pa", "eta_v", "eta_m", "phase"):
        assert col in rows[0]
    assert float(rows[-1]["t_s"]) == pytest.approx(0.5)
    assert 170 < float(rows[-1]["p_pump_bar"]) < 185 and rows[-1]["phase"] == "lift"
    assert "rows" in capsys.readouterr().err


def test_cli_simulate_scenario_path_and_config(tmp_path):
    scen = tmp_path / "mine.toml"
    scen.write_text('duration_s = 0.3\n[[phase]]\nkind = "lift"\nduration_s = 1\n[[sensor_fault]]\nx = 1\n')
    cfg = tmp_path / "cfg.toml"
    cfg.write_text("[load]\nmass_kg = 1000\n")
    out = tmp_path / "run.csv"
    assert main(["simulate", "--scenario", str(scen), "--out", str(out), "--config", str(cfg)]) == 0
    rows = _read_csv(out)
    assert len(rows) == 301 and float(rows[0]["payload_kg"]) == 1000


def test_cli_simulate_errors_are_one_line(tmp_path, capsys):
    out = str(tmp_path / "r.csv")
    assert main(["simulate", "--scenario", "nope", "--out", out]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "nope" in err and "nominal" in err and "design-point" in err
    bad = tmp_path / "bad.toml"
    bad.write_text('duration_s = 1\n[[phase]]\nkind = "lift"\nduration_s = 1\nspeed = 2\n')
    assert main(["simulate", "--scenario", str(bad), "--out", out]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "speed" in err and "bad.toml" in err
    assert main(["simulate", "--scenario", str(tmp_path / "none.toml"), "--out", out]) == 2
    assert "not found" in capsys.readouterr().err
