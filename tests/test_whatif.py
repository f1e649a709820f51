"""``hydrotwin whatif``: the energy balance of a bench recording against the plant's truth, and
each alternative circuit against an independent integral of its physics over the truth."""

from __future__ import annotations

import contextlib
import io
import json
import math
from importlib.resources import files

import numpy as np
import pytest
from scipy.integrate import trapezoid

from hydrotwin.adapters.cli.main import main
from hydrotwin.adapters.rig.scenario_files import load_builtin
from hydrotwin.twin import physics as ph
from hydrotwin.twin.params import Params
from hydrotwin.twin.plant.simulator import simulate
from hydrotwin.twin.whatif import WhatIfConfig

P = Params()
CFG = WhatIfConfig()
# two whole cycles and the third lift (which empties what the second lowering stored)
DURATION_S = 32.0
CLOSED = 0.005


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    d = tmp_path_factory.mktemp("whatif")
    rec = d / "run.log"
    assert main(["bench", "--scenario", "nominal", "--to", str(rec), "--duration", str(DURATION_S),
                 "--fast", "--seed", "1", "--truth", str(d / "truth.csv"), "--truth-every", "10"]) == 0
    # the bench's truth file has no loss columns: the same plant run again (deterministic) has
    # them; test_truth_is_the_bench_truth checks that the two agree
    truth = simulate(P, load_builtin("nominal"), DURATION_S)
    truth["csv"] = np.genfromtxt(d / "truth.csv", delimiter=",", names=True, dtype=None, encoding="utf-8")
    return rec, truth


@pytest.fixture(scope="module")
def doc(run):
    rec, _ = run
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["whatif", str(rec), "--json"]) == 0
    return json.loads(buf.getvalue())


def test_truth_is_the_bench_truth(run):
    _, tr = run
    csv = tr["csv"]
    rows = np.rint(csv["t_s"] / 1e-3).astype(int)
    assert len(rows) > 3000 and rows[-1] >= 31_990
    np.testing.assert_allclose(csv["tq_shaft_nm"], tr["tq_shaft_nm"][rows], rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(csv["p_pump_bar"], tr["p_pump_pa"][rows] / 1e5, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(csv["x_m"], tr["x_m"][rows], rtol=1e-6, atol=1e-9)


def _kj(truth, power) -> float:
    return float(trapezoid(power, truth["t_s"])) / 1e3


def test_json_keys_and_savings(doc):
    for k in ("duration_s", "input_energy_kJ", "useful_work_kJ", "losses", "alternatives"):
        assert k in doc
    assert doc["duration_s"] == pytest.approx(DURATION_S, abs=0.05)
    names = [a["name"] for a in doc["alternatives"]]
    for want in ("load-sensing", "accumulator", "unloading"):
        assert sum(want in n for n in names) == 1, names
    base = doc["input_energy_kJ"]
    for a in doc["alternatives"]:
        assert a["assumptions"]
        assert a["saving_pct"] == pytest.approx(100 * (1 - a["input_energy_kJ"] / base), abs=0.01)
        # no circuit lifts the load on less than the work of lifting it
        assert a["input_energy_kJ"] > doc["useful_work_kJ"]


def test_balance_closes_on_bench_truth(run, doc):
    _, tr = run
    lift = tr["valve_cmd"] > CLOSED
    true_in = _kj(tr, tr["p_shaft_w"])
    assert doc["input_energy_kJ"] == pytest.approx(true_in, rel=0.01)
    total = doc["useful_work_kJ"] + sum(doc["losses"].values())
    assert total == pytest.approx(true_in, rel=0.03)
    assert doc["balance_closure_pct"] < 3.0
    L = doc["losses"]
    g = P.load.gravity_m_per_s2
    # each large term against the plant's own account of it
    assert L["pump_friction"] == pytest.approx(_kj(tr, tr["loss_pump_friction_w"]), rel=0.03)
    assert L["pump_leakage"] == pytest.approx(_kj(tr, tr["loss_pump_leak_w"]), rel=0.05)
    assert L["relief"] == pytest.approx(_kj(tr, tr["loss_relief_w"] + tr["loss_unload_w"]), rel=0.03)
    assert L["throttling"] == pytest.approx(_kj(tr, np.where(lift, tr["loss_valve_w"], 0.0)), rel=0.03)
    useful = _kj(tr, np.where(lift, tr["payload_kg"] * g * np.maximum(tr["v_m_per_s"], 0.0), 0.0))
    assert doc["useful_work_kJ"] == pytest.approx(useful, rel=0.03)
    # useful work is payload x lift: three strokes, the last one whole by 32 s
    assert doc["useful_work_kJ"] == pytest.approx(3 * 500 * g * P.cylinder.stroke_m / 1e3, rel=0.05)


def _alt(doc, word):
    return next(a for a in doc["alternatives"] if word in a["name"])


def test_load_sensing_matches_independent_integral(run, doc):
    _, tr = run
    lift = tr["valve_cmd"] > CLOSED
    p_a = np.maximum(tr["p_cyl_pa"], 0.0)
    p_s = np.where(lift, np.minimum(p_a + CFG.margin_pa, P.relief.crack_pa), CFG.standby_pa)
    q = np.where(lift, P.cylinder.area_m2 * np.maximum(tr["v_m_per_s"], 0.0)
                 + tr["leak_coeff_m3_per_s_pa"] * p_a, 0.0) + CFG.control_flow_m3_per_s
    ev, em, _ = ph.efficiency_map(p_s, tr["t_oil_c"], P.efficiency, P.fluid)
    want = _kj(tr, q * p_s / (ev * em) + CFG.no_load_w)
    assert _alt(doc, "load-sensing")["input_energy_kJ"] == pytest.approx(want, rel=0.03)
    # the margin is the price: at the design point the pump sits 25 bar over ~18 bar, not at 180
    assert _alt(doc, "load-sensing")["saving_pct"] > 80


def test_unloading_matches_independent_integral(run, doc):
    _, tr = run
    lift = tr["valve_cmd"] > CLOSED
    q_th = tr["q_pump_theoretical_m3_per_s"]
    k = P.valve.discharge_coeff * P.unloader.area_m2 * math.sqrt(2 / P.fluid.density_kg_per_m3)
    p_u = (q_th / k) ** 2
    idle_w = q_th * p_u / tr["eta_m"]  # the plant's torque law D p / (2 pi eta_m) times n
    want = _kj(tr, np.where(lift, tr["p_shaft_w"], np.minimum(idle_w, tr["p_shaft_w"])))
    assert _alt(doc, "unloading")["input_energy_kJ"] == pytest.approx(want, rel=0.03)


def test_accumulator_matches_eq12_round_trips(run, doc):
    _, tr = run
    # sized for 500 kg: p_max 90 % of m g / A_p, p_min half of it, pre-charge 90 % of p_min
    gam, area = P.accumulator.gamma, P.cylinder.area_m2
    p_max = CFG.p_max_frac * 500 * P.load.gravity_m_per_s2 / area
    p_min = p_max / CFG.pressure_ratio
    p0 = CFG.precharge_frac * p_min
    v0 = P.cylinder.stroke_m * area / ((p0 / p_min) ** (1 / gam) - (p0 / p_max) ** (1 / gam))
    v1 = v0 * (p0 / p_min) ** (1 / gam)
    # two whole strokes stored (lowerings of cycles 0 and 1) and returned (lifts of cycles 1, 2);
    # gas work by Eq. (12) without its 1/eta_a, then eta_a on the way back, then the pump's eta_m
    w = float(ph.accumulator_energy(p_min, p_max, v1, gam, 1.0))
    assert w == pytest.approx((p_max * (v1 - area * P.cylinder.stroke_m) - p_min * v1) / (gam - 1),
                              rel=1e-9)  # the polytropic work, written out
    saving = 2 * P.accumulator.eta_a * w / 1e3 / float(np.median(tr["eta_m"]))
    base = doc["input_energy_kJ"]
    got = _alt(doc, "accumulator")["input_energy_kJ"]
    assert base - got == pytest.approx(saving, rel=0.03)
    assert got == pytest.approx(_kj(tr, tr["p_shaft_w"]) - saving, rel=0.03)
    # and it cannot give back more than lowering the load released
    assert base - got < doc["lowering_energy_kJ"]


def test_recording_without_torque_computes_the_rest(tmp_path, capsys):
    scen = tmp_path / "no-torque.toml"
    base = files("hydrotwin.twin.plant").joinpath("scenarios/nominal.toml").read_text(encoding="utf-8")
    scen.write_text(base + '\n[[sensor_fault]]\nkind = "dropout"\nsensor = "tq_shaft"\n'
                    'start_s = 0\nduration_s = 1e6\n', encoding="utf-8")
    rec = tmp_path / "nt.log"
    assert main(["bench", "--scenario", str(scen), "--to", str(rec), "--duration", "16", "--fast"]) == 0
    capsys.readouterr()
    assert main(["whatif", str(rec), "--json"]) == 0
    out = capsys.readouterr()
    err = [ln for ln in out.err.splitlines() if ln.strip()]
    assert len(err) == 1 and "shaft torque" in err[0] and "not computed" in err[0]
    d = json.loads(out.out)
    assert d["input_energy_kJ"] is None and d["losses"]["pump_friction"] is None
    assert d["useful_work_kJ"] > 0 and d["losses"]["relief"] > 0 and d["losses"]["pump_leakage"] > 0
    ls = _alt(d, "load-sensing")
    assert ls["input_energy_kJ"] > 0 and ls["saving_pct"] is None


def test_rrd_whatif_panel(run, tmp_path):
    rr = pytest.importorskip("rerun")
    rec, _ = run
    out = tmp_path / "w.rrd"
    assert main(["whatif", str(rec), "--rrd", str(out)]) == 0
    series = {}
    for chunk in rr.chunk.RrdReader(str(out)).stream():
        if not chunk.is_static and "/whatif/" in chunk.entity_path:
            d = chunk.to_record_batch().to_pydict()
            series.setdefault(chunk.entity_path, []).extend(v[0] for v in d["Scalars:scalars"])
    names = " ".join(series)
    for want in ("recorded", "load-sensing", "accumulator", "unloading"):
        assert want in names, names
    rec_kj = next(v for k, v in series.items() if k.endswith("recorded"))
    assert np.all(np.diff(rec_kj) >= 0) and rec_kj[-1] > 100


def _trace(n=500, dt=0.02, **over):
    """A synthetic steady lift at the design point: 45 L/min at 180 bar, 18.3 bar in the cap."""
    from hydrotwin.twin.energy import Trace

    v = 45e-3 / 60 / P.cylinder.area_m2
    cols = dict(t_s=np.arange(n) * dt, p_pump_pa=np.full(n, 180e5), p_cyl_pa=np.full(n, 18.28e5),
                q_pump_m3_per_s=np.full(n, 45e-3 / 60), valve_cmd=np.ones(n), t_oil_c=np.full(n, 40.0),
                n_shaft_rad_per_s=np.full(n, P.pump.speed_rad_per_s),
                tq_shaft_nm=np.full(n, P.pump.displacement_m3_per_rev * 180e5 / (2 * math.pi * 0.88)),
                v_m_per_s=np.full(n, v), payload_kg=np.full(n, 500.0), leak_coeff=np.zeros(n),
                eta_m=np.full(n, 0.88))
    cols.update(over)
    return Trace(**cols)


def test_steady_lift_balance_is_the_design_point():
    """On a steady lift the balance is the report's design point times the duration."""
    from hydrotwin.twin.energy import balance
    from hydrotwin.twin.report import design_point

    tr = _trace()
    b = balance(tr, P)
    dur = 500 * 0.02
    assert b.duration_s == pytest.approx(dur)
    d = design_point(P)
    q_th = P.pump.theoretical_flow_m3_per_s
    assert b.input_j == pytest.approx(q_th * 180e5 / 0.88 * dur, rel=1e-9)
    assert b.losses_j["throttling"] == pytest.approx(d["throttling_loss"] * dur, rel=0.01)
    assert b.useful_j == pytest.approx(500 * P.load.gravity_m_per_s2 * d["velocity"] * dur, rel=1e-9)
    assert b.closure < 0.01


def test_missing_speed_says_what_is_not_computed():
    from hydrotwin.twin.whatif import what_if

    n = 500
    wi = what_if(_trace(n, n_shaft_rad_per_s=np.full(n, np.nan), tq_shaft_nm=np.full(n, np.nan)), P)
    d = wi.as_dict()
    assert set(d["missing"]) == {"shaft speed", "shaft torque"}
    assert d["input_energy_kJ"] is None and d["losses"]["pump_leakage"] is None
    assert d["losses"]["throttling"] > 0 and d["useful_work_kJ"] > 0
    ls, acc, unl = d["alternatives"]
    assert ls["input_energy_kJ"] > d["useful_work_kJ"] and ls["saving_pct"] is None
    assert acc["input_energy_kJ"] is None and unl["input_energy_kJ"] is None
