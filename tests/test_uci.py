"""The UCI hydraulic test rig: import, verdicts through replay, cross-validated leakage detection.

The data set is not ours to ship: these tests read it from ``../shared/data/uci-hydraulic-1hz``
relative to the repository and skip where it is absent (see docs/uci-rig.md).
"""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest

from hydrotwin.adapters.cli.main import main
from hydrotwin.adapters.zenoh.jsonl_recording import JsonlRecordingReader
from hydrotwin.adapters.uci_import import read_rig
from hydrotwin.adapters.zenoh.telemetry import TelemetryDecoder
from hydrotwin.twin import physics as ph
from hydrotwin.twin.blocks import CH, N_CH, Block
from hydrotwin.twin.params import EfficiencyMap, Fluid
from hydrotwin.twin.verdicts import VERDICTS, CycleVerdicts, VerdictConfig

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data" / "uci-hydraulic-1hz"
RIG = REPO / "configs" / "uci-rig.toml"

SLICE = REPO / "recordings" / "uci-rig-slice.jsonl.gz"
SLICE_ENV = REPO / "recordings" / "uci-rig-slice.envelope.toml"
SLICE_LABELS = REPO / "recordings" / "uci-rig-slice.labels.csv"
CLASS_VERDICT = {0: "passed", 1: "warning", 2: "alarm"}  # leakage label none, weak, severe

needs_data = pytest.mark.skipif(not (DATA / "PS1.txt").exists(),
                                reason=f"UCI hydraulic data set not at {DATA}")


def _eval_module():
    spec = importlib.util.spec_from_file_location("uci_eval", REPO / "benchmarks" / "uci_eval.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_import_refuses_a_damaged_matrix_with_file_and_line(tmp_path, capsys):
    for name in ("PS1", "FS1", "EPS1", "TS1"):
        (tmp_path / f"{name}.txt").write_text("\t".join(["1.0"] * 60) + "\n")
    (tmp_path / "FS1.txt").write_text("\t".join(["1.0"] * 60) + "\n" + "\t".join(["x"] * 60) + "\n")
    rc = main(["import", "uci", str(tmp_path), "--out", str(tmp_path / "r.jsonl")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "FS1.txt:2: not a number" in err and "\n" not in err
    (tmp_path / "FS1.txt").write_text("\t".join(["1.0"] * 59) + "\n")
    assert main(["import", "uci", str(tmp_path), "--out", str(tmp_path / "r.jsonl")]) == 2
    assert "FS1.txt:1: expected 60 columns" in capsys.readouterr().err


@needs_data
def test_import_keeps_cycles_and_values_and_never_the_labels(tmp_path):
    rig = read_rig(DATA)
    assert rig.ps1_bar.shape == (len(rig.cycles), 60) and rig.labels is not None
    out = tmp_path / "rig.jsonl"
    assert main(["import", "uci", str(DATA), "--out", str(out), "--cycles", "0-10"]) == 0
    reader = JsonlRecordingReader(out)
    dec = TelemetryDecoder()
    samples, objs = [], []
    for rec in reader:
        samples += dec.decode_record(rec)
        objs += json.loads(rec.payload)
    assert not reader.damage and not dec.rejected
    rows = [int(np.flatnonzero(rig.cycles == c)[0]) for c in (0, 2, 4, 6, 8, 10)]
    assert len(samples) == 6 * 60
    assert reader.header["cycle_s"] == 60
    for k, s in enumerate(samples):
        row, sec = rows[k // 60], k % 60
        cyc = int(rig.cycles[row])
        assert objs[k]["cycle"] == cyc and math.floor(s.t_s / 60) == cyc and s.seq == k
        assert s.p_pump_pa == pytest.approx(rig.ps1_bar[row, sec] * 1e5, abs=1)
        assert s.q_pump_m3_per_s == pytest.approx(rig.fs1_lpm[row, sec] / 60000, abs=1e-10)
        assert s.t_oil_c == pytest.approx(rig.ts1_c[row, sec], abs=1e-3)
        # shaft power the twin computes is the motor's electrical power, whatever the speed
        assert s.tq_shaft_nm * s.n_shaft_rad_per_s == pytest.approx(rig.eps1_w[row, sec], rel=1e-6)
    label_words = ("leak", "cooler", "valve", "accumulator", "stable", "profile")
    assert not any(w in key for o in objs for key in o for w in label_words)


@needs_data
def test_replay_gives_one_verdict_per_cycle_in_events_and_summary(tmp_path):
    rec, healthy = tmp_path / "rig.jsonl", tmp_path / "healthy.txt"
    assert main(["import", "uci", str(DATA), "--out", str(rec), "--cycles", "1300-1700",
                 "--healthy-out", str(healthy), "--labels-out", str(tmp_path / "labels.csv")]) == 0
    env = tmp_path / "env.toml"
    assert main(["calibrate", str(rec), "--config", str(RIG), "--cycles", f"@{healthy}",
                 "--out", str(env)]) == 0
    summ, ev = tmp_path / "s.json", tmp_path / "e.jsonl"
    assert main(["replay", str(rec), "--fast", "--quiet", "--config", str(env),
                 "--summary", str(summ), "--events", str(ev)]) == 0
    (act,) = json.loads(summ.read_text())["actuators"].values()
    verdicts = act["cycles"]["verdicts"]
    assert [v["cycle"] for v in verdicts] == list(range(1300, 1701, 2))
    events = [json.loads(x) for x in ev.read_text().splitlines()]
    cv = {e["cycle"]: e["state"] for e in events if e["kind"] == "cycle_verdict"}
    assert cv == {v["cycle"]: v["verdict"] for v in verdicts}
    c = act["cycles"]
    assert c["passed"] + c["warning"] + c["alarm"] + c["undetermined"] == 201
    for v in verdicts:
        assert v["verdict"] in VERDICTS
        if v["verdict"] == "undetermined":
            assert v["lost_flow_lpm"] is None and v["lost_flow_sigma_lpm"] is None
        else:
            assert math.isfinite(v["lost_flow_lpm"]) and 0 < v["lost_flow_sigma_lpm"] < 0.1


@needs_data
@pytest.mark.slow
def test_cross_validated_leakage_detection_and_severity_meet_the_targets():
    ev = _eval_module()
    r = ev.evaluate(DATA, folds=5, split="block")
    assert r["severe_recall"] >= 0.99, r
    assert r["weak_recall"] >= 0.95, r
    assert r["false_alarm_rate"] <= 0.02, r
    # severity: none -> passed, weak -> warning, severe -> alarm
    assert r["accuracy_3class"] >= 0.98, r
    assert min(r["recall_3class"].values()) >= 0.97, r


# ---------------------------------------------------------------- severity, without the data set

def _block(t: float, p_pa: float, q: float, t_c: float, p_in_w: float, n_rad: float = 150.0) -> Block:
    mean = np.full(N_CH, np.nan)
    mean[CH["p_pump_pa"]], mean[CH["q_pump_m3_per_s"]], mean[CH["t_oil_c"]] = p_pa, q, t_c
    mean[CH["n_shaft_rad_per_s"]], mean[CH["tq_shaft_nm"]] = n_rad, p_in_w / n_rad
    z = np.zeros(N_CH, dtype=bool)
    return Block(t_s=t, t_mid_s=t, first_seq=int(t), expected=1, received=1, mean=mean,
                 count=np.ones(N_CH, dtype=int), faulty=z, stuck=z)


@pytest.mark.parametrize("lost_lpm, want", [(0.0, "passed"), (0.2, "warning"), (0.5, "alarm")])
def test_lost_flow_is_the_flow_the_healthy_map_would_deliver_at_the_same_power(lost_lpm, want):
    emap, fluid = EfficiencyMap(), Fluid()
    cfg = VerdictConfig(cycle_s=100, lost_flow_warning_m3_per_s=0.13 / 60000,
                        lost_flow_alarm_m3_per_s=0.36 / 60000, map_sigma=0.001)
    cv = CycleVerdicts("a", emap, fluid, 0.01, cfg)
    rng = np.random.default_rng(2)
    expect = []
    for k in range(40):  # one cycle: pressures and temperatures vary, the input power too
        p, t_c, p_in = rng.uniform(130e5, 170e5), rng.uniform(35, 50), rng.uniform(2000, 2600)
        q_map = float(ph.overall_efficiency_at(p, t_c, emap, fluid)) * p_in / p  # Eq. 6 for q
        lost = lost_lpm / 60000 * (1 + 0.05 * rng.normal())
        expect.append(lost)
        # steady in p and q block to block (the selector's rule) by repeating each point twice
        for j in range(2):
            assert cv.update(_block(2 * k + j + 0.5, p, q_map - lost, t_c, p_in)) == []
    (ev,) = cv.finish()
    d = ev.as_dict()
    assert d["kind"] == "cycle_verdict" and d["verdict"] == d["state"] == want
    # the first block of each pair has no steady predecessor: the second ones count
    assert d["informative"] == 40
    assert d["lost_flow_lpm"] == pytest.approx(np.mean(expect) * 60000, abs=1e-6)
    assert d["lost_flow_sigma_lpm"] > 0.001 * 2000 / 170e5 * 60000  # at least the map's own part
    assert cv.summary()[want] == 1


def test_without_bands_a_cycle_is_judged_on_the_efficiency_band():
    cfg = VerdictConfig(cycle_s=60)
    cv = CycleVerdicts("a", EfficiencyMap(), Fluid(), 0.01, cfg)
    assert cv.grade(-0.02, 1.0) == "alarm" and cv.grade(-0.005, 1.0) == "passed"


def _labels(path: Path) -> dict[int, int]:
    rows = path.read_text().splitlines()
    col = rows[0].split(",").index("leakage")
    return {int(r.split(",")[0]): int(float(r.split(",")[col])) for r in rows[1:]}


def test_the_shipped_slice_of_the_real_rig_replays_to_graded_verdicts(tmp_path):
    # 62 real cycles (CC BY 4.0, recordings/README.md), its envelope calibrated on the healthy
    # cycles outside the slice: the verdicts grade the leak like the labels do
    assert SLICE.stat().st_size + SLICE_ENV.stat().st_size < 200_000
    summ, ev = tmp_path / "s.json", tmp_path / "e.jsonl"
    assert main(["replay", str(SLICE), "--fast", "--quiet", "--config", str(SLICE_ENV),
                 "--summary", str(summ), "--events", str(ev)]) == 0
    (act,) = json.loads(summ.read_text())["actuators"].values()
    got = {v["cycle"]: v for v in act["cycles"]["verdicts"]}
    labels = _labels(SLICE_LABELS)
    assert sorted(got) == sorted(labels) and len(labels) == 62
    right = {k: [got[c]["verdict"] == CLASS_VERDICT[k] for c in labels if labels[c] == k] for k in (0, 1, 2)}
    assert all(len(r) >= 20 for r in right.values())
    # every class at least 95 % (one severe cycle, the first after a valve change, reads weak)
    assert all(sum(r) >= 0.95 * len(r) for r in right.values()), right
    # more leak, more lost flow: the classes' medians in order, healthy near zero
    med = {k: float(np.median([got[c]["lost_flow_lpm"] for c in labels if labels[c] == k])) for k in (0, 1, 2)}
    assert abs(med[0]) < 0.05 < med[1] < med[2]
    events = [json.loads(x) for x in ev.read_text().splitlines()]
    cv = {e["cycle"]: e for e in events if e["kind"] == "cycle_verdict"}
    assert {c: e["verdict"] for c, e in cv.items()} == {c: v["verdict"] for c, v in got.items()}
    assert {e["severity"] for e in cv.values() if e["verdict"] == "alarm"} == {"alarm"}
