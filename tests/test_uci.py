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

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data" / "uci-hydraulic-1hz"
RIG = REPO / "configs" / "uci-rig.toml"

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
    assert act["cycles"]["flagged"] + act["cycles"]["passed"] + act["cycles"]["undetermined"] == 201


@needs_data
@pytest.mark.slow
def test_cross_validated_leakage_detection_meets_the_targets():
    ev = _eval_module()
    r = ev.evaluate(DATA, folds=5, split="block")
    assert r["severe_recall"] >= 0.99, r
    assert r["weak_recall"] >= 0.95, r
    assert r["false_alarm_rate"] <= 0.02, r
