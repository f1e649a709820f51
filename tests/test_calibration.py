"""Calibration of the efficiency map: bench data with known coefficients is recovered.

Bench data here is eta_o from Eqs. (6)-(9) (``hydrotwin.twin.physics``, the twin's own map) with known
coefficients plus white noise, either as arrays straight into ``fit_map`` or as a 1 Hz pump
telemetry recording that goes through ``hydrotwin calibrate`` and ``hydrotwin replay``.
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from hydrotwin.adapters.cli.main import main
from hydrotwin.adapters.zenoh.jsonl_recording import JsonlRecordingWriter
from hydrotwin.twin import physics as ph
from hydrotwin.twin.calibration import CalibrationRefused, FitConfig, calibrated_doc, fit_map
from hydrotwin.twin.config import config_from_toml
from hydrotwin.twin.envelope import EnvelopeMonitor
from hydrotwin.twin.params import EfficiencyMap, Fluid

REPO = Path(__file__).resolve().parents[1]
RIG = REPO / "configs" / "uci-rig.toml"
TRUE = EfficiencyMap(eta_v0=0.91, eta_m0=0.88, k_p=0.08, k_temp=0.003, k_mu=0.12, ref_pa=160e5)
FLUID = Fluid(alpha_per_c=0.02)


def bench(emap=TRUE, fluid=FLUID, n=4000, noise=0.002, seed=1, p_range=(120e5, 200e5),
          t_range=(30.0, 65.0)):
    rng = np.random.default_rng(seed)
    p = rng.uniform(*p_range, n)
    t = rng.uniform(*t_range, n)
    eta = ph.efficiency_map(p, t, emap, fluid)[2] + rng.normal(0, noise, n)
    return p, t, eta


def test_fit_recovers_known_coefficients_with_alpha_kept():
    p, t, eta = bench()
    cal = fit_map(p, t, eta, EfficiencyMap(ref_pa=160e5), FLUID,
                  config=FitConfig(fit_alpha=False, ref_pa=160e5))
    e = cal.emap
    assert e.eta_v0 * e.eta_m0 == pytest.approx(TRUE.eta_v0 * TRUE.eta_m0, abs=3e-4)
    assert e.k_p == pytest.approx(TRUE.k_p, abs=0.005)
    assert e.k_temp == pytest.approx(TRUE.k_temp, abs=3e-4)
    assert e.k_mu == pytest.approx(TRUE.k_mu, rel=0.1)
    assert cal.alpha_per_c == FLUID.alpha_per_c and not cal.alpha_fitted
    # per-point residual spread is the noise; the band is band_k of it
    assert cal.sigma == pytest.approx(0.002, rel=0.1)
    assert cal.eff_tol == pytest.approx(cal.band_k * cal.sigma)


# rounding-sized perturbations of the data (another BLAS or CPU rounds differently): the
# identifiability decision must not depend on them
PERTURB = (0.0, 1e-9, -1e-9)


@pytest.mark.parametrize("seed", [1, 2, 3])
@pytest.mark.parametrize("perturb", PERTURB)
def test_alpha_is_fitted_where_the_data_can_tell(seed, perturb):
    # no volumetric temperature term: the temperature curve is the viscosity's alone
    truth = replace(TRUE, k_temp=0.0, k_mu=0.15)
    fluid = Fluid(alpha_per_c=0.045)
    p, t, eta = bench(truth, fluid, noise=0.0005, t_range=(25.0, 75.0), seed=seed)
    cal = fit_map(p, t, eta * (1 + perturb), EfficiencyMap(ref_pa=160e5), Fluid(),
                  config=FitConfig(ref_pa=160e5))
    assert cal.alpha_fitted, cal.alpha_note
    assert cal.alpha_per_c == pytest.approx(0.045, rel=0.1)
    assert cal.emap.k_mu == pytest.approx(0.15, rel=0.15)


@pytest.mark.parametrize("seed", [1, 2, 3, 4, 5])
@pytest.mark.parametrize("perturb", PERTURB)
def test_alpha_kept_when_the_data_cannot_tell(seed, perturb):
    # k_T and k_mu alpha both set the slope; with noise and a narrow span alpha is not determined
    # (k_mu often lands on its bound 0, where alpha has no effect at all: rounding then decides
    # the size of alpha's "sigma" from a singular J'J, which is what used to flip the decision)
    p, t, eta = bench(noise=0.004, t_range=(35.0, 45.0), seed=seed)
    cal = fit_map(p, t, eta * (1 + perturb), EfficiencyMap(), Fluid(alpha_per_c=0.03))
    assert not cal.alpha_fitted and cal.alpha_per_c == 0.03
    assert "not identifiable" in cal.alpha_note


def test_a_parameter_the_data_does_not_move_has_infinite_sigma():
    from hydrotwin.twin.calibration import _sigmas

    rng = np.random.default_rng(0)
    J = rng.normal(size=(50, 3))
    J[:, 2] = 0.0  # alpha's column while k_mu = 0
    sig = _sigmas(J, 1.0)
    assert sig[2] == math.inf and all(math.isfinite(s) for s in sig[:2])
    # a well-posed Jacobian: the sigmas of (J'J)^-1
    J[:, 2] = rng.normal(size=50)
    ref = np.sqrt(np.diag(np.linalg.inv(J.T @ J)))
    assert _sigmas(J, 1.0) == pytest.approx(ref, rel=1e-9)


def test_band_of_per_cycle_means():
    rng = np.random.default_rng(3)
    cycles = np.repeat(np.arange(200), 40)
    p = rng.uniform(140e5, 170e5, len(cycles))
    t = 35 + 20 * cycles / 200 + rng.normal(0, 0.2, len(cycles))
    offset = rng.normal(0, 0.0015, 200)[cycles]  # cycle-to-cycle spread
    eta = ph.efficiency_map(p, t, TRUE, FLUID)[2] + offset + rng.normal(0, 0.003, len(cycles))
    cal = fit_map(p, t, eta, EfficiencyMap(), FLUID, groups=cycles, config=FitConfig(fit_alpha=False))
    # per-cycle mean: sqrt(0.0015^2 + 0.003^2/40)
    assert cal.sigma == pytest.approx(math.hypot(0.0015, 0.003 / math.sqrt(40)), rel=0.2)
    assert cal.n_groups == 200


@pytest.mark.parametrize("what, kwargs, reason", [
    ("pressure", dict(p_range=(150e5, 150.2e5)), "no pressure spread"),
    ("temperature", dict(t_range=(40.0, 41.0)), "no temperature spread"),
    ("points", dict(n=10), "need at least 20"),
])
def test_refuses_data_that_cannot_determine_the_fit(what, kwargs, reason):
    p, t, eta = bench(**kwargs)
    with pytest.raises(CalibrationRefused, match=reason):
        fit_map(p, t, eta)


def test_refuses_too_few_cycles_for_a_band():
    p, t, eta = bench()
    with pytest.raises(CalibrationRefused, match="cycles"):
        fit_map(p, t, eta, groups=np.arange(len(p)) % 3)


def test_calibrated_doc_loads_and_the_monitor_uses_the_calibrated_map():
    p, t, eta = bench()
    cal = fit_map(p, t, eta, EfficiencyMap(), FLUID, config=FitConfig(fit_alpha=False))
    base = tomllib.loads(RIG.read_text())
    from hydrotwin.adapters.cli.commands.calibrate_cmd import toml_text

    params, cfg = config_from_toml(toml_text(calibrated_doc(base, cal), ["test"]))
    assert cfg.envelope.eff_tol == pytest.approx(cal.eff_tol, rel=1e-4)
    assert cfg.estimator.circuit == "pump" and cfg.verdicts.cycle_s == 60
    mon = EnvelopeMonitor("a", params.efficiency, params.fluid, cfg.envelope)
    for pp, tt in [(150e5, 40.0), (190e5, 60.0), (130e5, 33.0)]:
        assert mon.expected(pp, tt) == pytest.approx(
            float(ph.efficiency_map(pp, tt, TRUE, FLUID)[2]), abs=1e-3)


# ---------------------------------------------------------------- through the command line

def write_bench_recording(path: Path, cycles: int, emap=TRUE, fluid=FLUID, drop=0.0,
                          t_oil=None, seed=5) -> None:
    """A pump rig at 1 Hz: 60 s cycles of pressure steps, oil warming over the cycles."""
    rng = np.random.default_rng(seed)
    rpm = 1440.0
    omega = rpm * 2 * math.pi / 60
    steps = np.repeat([185.0, 145.0, 155.0, 165.0, 150.0, 175.0], 10)  # bar, 10 s each
    with JsonlRecordingWriter(path, overwrite=True) as w:
        for c in range(cycles):
            temp = (35.0 + 25.0 * c / max(cycles - 1, 1)) if t_oil is None else t_oil
            objs = []
            for s in range(60):
                p = steps[s] + rng.normal(0, 0.1)
                q = 8.0 * (1 + rng.normal(0, 0.001))
                eta = float(ph.efficiency_map(p * 1e5, temp, emap, fluid)[2]) - drop
                eta *= 1 + rng.normal(0, 0.002)
                power = p * 1e5 * q / 60000 / eta
                objs.append({"seq": c * 60 + s, "t": c * 60 + s + 0.5, "p_pump_bar": round(p, 4),
                             "q_pump_lpm": round(q, 5), "t_oil_c": round(temp + rng.normal(0, 0.05), 3),
                             "n_rpm": rpm, "tq_nm": round(power / omega, 5), "cycle": c})
            w.write_raw(objs[-1]["t"], "hydraulics/bench/pump/telemetry",
                        json.dumps(objs, separators=(",", ":")).encode())


def test_calibrate_command_recovers_bench_coefficients_and_replay_judges_cycles(tmp_path, capsys):
    healthy = tmp_path / "healthy.jsonl"
    write_bench_recording(healthy, 40)
    out = tmp_path / "env.toml"
    assert main(["calibrate", str(healthy), "--config", str(RIG), "--fix-alpha",
                 "--out", str(out)]) == 0
    doc = tomllib.loads(out.read_text())
    eff = doc["efficiency"]
    assert eff["eta_v0"] * eff["eta_m0"] == pytest.approx(
        float(ph.efficiency_map(eff["ref_bar"] * 1e5, 40.0, TRUE, FLUID)[2]), abs=1e-3)
    assert eff["k_temp"] == pytest.approx(TRUE.k_temp, abs=1e-3)
    assert eff["k_p"] == pytest.approx(TRUE.k_p, abs=0.02)
    assert doc["fluid"]["alpha_per_c"] == FLUID.alpha_per_c
    assert 0 < doc["envelope"]["eff_tol"] < 0.01
    assert doc["estimator"]["circuit"] == "pump"  # the base config came along

    assert doc["verdicts"]["map_sigma"] > 0  # the map's own spread, for the lost flow's sigma

    # the same machine, new cycles: all pass; 3 %-points less efficient: each cycle loses
    # 0.03 q / eta_o of flow (Eq. 6 at the same input power), 0.3 L/min: inside the rig
    # config's warning band (0.13-0.36 L/min)
    for name, drop, want in (("same", 0.0, "passed"), ("leaky", 0.03, "warning")):
        rec = tmp_path / f"{name}.jsonl"
        write_bench_recording(rec, 12, drop=drop, seed=11)
        summ, ev = tmp_path / f"{name}.json", tmp_path / f"{name}.ev.jsonl"
        assert main(["replay", str(rec), "--fast", "--quiet", "--config", str(out),
                     "--summary", str(summ), "--events", str(ev)]) == 0
        (act,) = json.loads(summ.read_text())["actuators"].values()
        verdicts = act["cycles"]["verdicts"]
        assert [v["cycle"] for v in verdicts] == list(range(12))
        assert {v["verdict"] for v in verdicts} == {want}
        events = [json.loads(x) for x in ev.read_text().splitlines()]
        cv = [e for e in events if e["kind"] == "cycle_verdict"]
        assert [e["cycle"] for e in cv] == list(range(12)) and {e["state"] for e in cv} == {want}
        assert all(e["verdict"] == e["state"] for e in cv)
        for v in verdicts:
            eta_meas = v["departure"] + next(e["expected"] for e in cv if e["cycle"] == v["cycle"])
            analytic = drop * 8.0 / eta_meas if drop else 0.0
            assert 0 < v["lost_flow_sigma_lpm"] < 0.05
            assert v["lost_flow_lpm"] == pytest.approx(analytic, abs=4 * v["lost_flow_sigma_lpm"])


def test_calibrate_command_refuses_with_a_reason(tmp_path, capsys):
    rec = tmp_path / "warm.jsonl"
    write_bench_recording(rec, 10, t_oil=45.0)
    rc = main(["calibrate", str(rec), "--config", str(RIG), "--out", str(tmp_path / "x.toml")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "no temperature spread" in err and "\n" not in err
    assert not (tmp_path / "x.toml").exists()
