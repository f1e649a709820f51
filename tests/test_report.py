"""The design-point report against NOTES.md's corrected numbers."""

import json
import subprocess
import sys

import pytest

from hydrotwin.twin.params import Params, params_from_toml
from hydrotwin.twin.report import report_rows

REQUIRED = ["force_kN", "velocity_m_per_s", "chamber_volume_m3", "load_pressure_bar",
            "stroke_time_s", "pressure_rise_Pa_per_s", "hydraulic_power_kW", "input_power_kW",
            "overall_efficiency", "power_loss_kW", "friction_loss_kW", "leakage_loss_kW",
            "accumulator_energy_kJ", "lowering_energy_kJ", "throttling_loss_kW",
            "system_efficiency"]

# key: (recomputed value per NOTES.md, tolerance, does the paper hold)
EXPECTED = {
    "force_kN": (50.94, 0.06, True), "velocity_m_per_s": (0.2653, 0.0005, True),
    "chamber_volume_m3": (1.414e-3, 2e-6, True), "load_pressure_bar": (17.33, 0.03, True),
    "stroke_time_s": (1.887, 0.003, True), "pressure_rise_Pa_per_s": (7.92e8, 0.05e8, True),
    "hydraulic_power_kW": (13.50, 0.005, True), "input_power_kW": (16.50, 0.01, True),
    "overall_efficiency": (0.8184, 0.0001, True), "power_loss_kW": (2.996, 0.002, True),
    "friction_loss_kW": (1.98, 0.005, False), "leakage_loss_kW": (1.02, 0.005, False),
    "accumulator_energy_kJ": (16.9, 0.05, False), "lowering_energy_kJ": (2.45, 0.005, None),
    "throttling_loss_kW": (12.1, 0.1, None), "system_efficiency": (0.079, 0.001, None),
    "friction_share": (0.661, 0.001, False), "rise_to_80pct_s": (0.019, 0.002, False),
    "map_efficiency_literal": (0.719, 0.0005, False), "damping_ratio": (0.008, 0.0005, False),
    "recoverable_share": (0.096, 0.002, False),
}


def test_rows_match_notes():
    rows = {r.key: r for r in report_rows()}
    for key in REQUIRED:
        assert key in rows
    for key, (value, tol, holds) in EXPECTED.items():
        r = rows[key]
        assert r.value == pytest.approx(value, abs=tol), key
        assert r.holds is holds, key
        if holds is False:
            assert r.note, key


def test_figures_come_from_physics_not_literals():
    p = params_from_toml("[load]\nmass_kg = 1000\n[design]\nflow_lpm = 30", "t.toml")
    rows = {r.key: r.value for r in report_rows(p)}
    base = {r.key: r.value for r in report_rows(Params())}
    assert rows["lowering_energy_kJ"] == pytest.approx(2 * base["lowering_energy_kJ"])
    assert rows["hydraulic_power_kW"] == pytest.approx(base["hydraulic_power_kW"] * 30 / 45)
    assert rows["velocity_m_per_s"] == pytest.approx(base["velocity_m_per_s"] * 30 / 45)


def test_cli_json_shape():
    r = subprocess.run([sys.executable, "-m", "hydrotwin", "report", "--json"],
                       capture_output=True, text=True, check=True)
    doc = json.loads(r.stdout)
    assert {"key", "quantity", "unit", "paper", "value", "holds", "note"} <= set(doc["rows"][0])
    keys = [row["key"] for row in doc["rows"]]
    assert set(REQUIRED) <= set(keys)


def test_cli_table():
    r = subprocess.run([sys.executable, "-m", "hydrotwin", "report"], capture_output=True,
                       text=True, check=True)
    row = next(ln.split() for ln in r.stdout.splitlines() if ln.startswith("friction_loss_kW "))
    assert row[:5] == ["friction_loss_kW", "1.26", row[2], "kW", "NO"]  # the paper's value does not hold
