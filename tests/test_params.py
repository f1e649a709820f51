"""Parameters: the paper's Table I defaults and TOML loading with units."""

import dataclasses
import math
import subprocess
import sys

import pytest

from hydrotwin.twin.params import ConfigError, Params, params_from_toml


def test_table_one_defaults():
    p = Params()
    assert p.load.mass_kg == 500 and p.cylinder.bore_m == 0.06 and p.cylinder.stroke_m == 0.5
    assert p.fluid.bulk_modulus_pa == 1.5e9 and p.cylinder.damping_n_s_per_m == 1000
    assert p.cylinder.leak_coeff_m3_per_s_pa == 1e-12 and p.fluid.density_kg_per_m3 == 870
    assert (p.efficiency.eta_v0, p.efficiency.eta_m0) == (0.93, 0.88)
    assert p.fluid.alpha_per_c == 0.02 and p.efficiency.rated_pa == 200e5
    assert (p.efficiency.k_p, p.efficiency.k_temp, p.efficiency.k_mu) == (0.05, 0.004, 0.08)
    # NOTES: pump 32.26 cm3/rev at 1500 rpm delivers 48.39 L/min theoretical, 45 at 180 bar
    q_th = p.pump.theoretical_flow_m3_per_s
    assert q_th * 60e3 == pytest.approx(48.39, abs=0.01)
    eta_v = 1 - p.pump.leak_coeff_m3_per_s_pa * 180e5 / q_th
    assert eta_v == pytest.approx(0.93, abs=0.001)


def test_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        Params().cylinder.bore_m = 1.0  # type: ignore[misc]


def test_units_converted_once_to_si():
    p = params_from_toml("""
[cylinder]
bore_mm = 80
leak_coeff_lpm_per_bar = 0.06
[design]
pressure_bar = 150
flow_lpm = 30
[pump]
speed_rpm = 1800
displacement_cm3_per_rev = 20
[thermal]
initial_k = 313.15
""", "t.toml")
    assert p.cylinder.bore_m == pytest.approx(0.08)
    assert p.cylinder.leak_coeff_m3_per_s_pa == pytest.approx(1e-11)
    assert p.design.pressure_pa == pytest.approx(150e5)
    assert p.design.flow_m3_per_s == pytest.approx(5e-4)
    assert p.pump.speed_rad_per_s == pytest.approx(1800 * 2 * math.pi / 60)
    assert p.thermal.initial_c == pytest.approx(40.0)
    assert p.cylinder.stroke_m == 0.5  # untouched keys keep the paper's value


@pytest.mark.parametrize("text,needle", [
    ("[cylinder]\nbore = 60", "cylinder.bore: missing unit"),
    ("[cylinder]\nbore_bar = 60", "cylinder.bore_bar: unit 'bar' is a pressure, expected a length"),
    ("[cylinder]\nwidth_mm = 60", "cylinder.width_mm: unknown key"),
    ("[cylinders]\nbore_mm = 60", "[cylinders]: unknown section"),
    ("[cylinder]\nbore_mm = -60", "cylinder.bore_mm: must be positive"),
    ("[cylinder]\nleak_coeff_m3_per_s_pa = -1e-12", "must not be negative"),
    ("[cylinder]\nbore_mm = nan", "cylinder.bore_mm: value must be finite"),
    ("[cylinder]\nbore_mm = inf", "value must be finite"),
    ("[cylinder]\nbore_mm = 'big'", "expected a number"),
    ("[efficiency]\neta_v0 = 1.3", "efficiency.eta_v0: must be in (0, 1]"),
    ("[efficiency]\nform = 'fancy'", "efficiency.form: must be one of"),
    ("[cylinder]\nrod_mm = 70", "rod diameter must be smaller"),
    ("[cylinder\n", "invalid TOML"),
])
def test_config_errors_are_one_line_naming_file_and_key(text, needle):
    with pytest.raises(ConfigError) as exc:
        params_from_toml(text, "bad.toml")
    msg = str(exc.value)
    assert msg.startswith("bad.toml: ") and needle in msg and "\n" not in msg


def test_cli_config_error_has_no_traceback(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("[cylinder]\nbore = 60\n")
    r = subprocess.run([sys.executable, "-m", "hydrotwin", "report", "--config", str(f)],
                       capture_output=True, text=True)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert r.stderr.strip().count("\n") == 0 and "bore: missing unit" in r.stderr
    r = subprocess.run([sys.executable, "-m", "hydrotwin", "report", "--config",
                        str(tmp_path / "missing.toml")], capture_output=True, text=True)
    assert r.returncode == 2 and "not found" in r.stderr and "Traceback" not in r.stderr
