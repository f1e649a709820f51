"""The shipped bench recordings (``recordings/``): readable by python-can and cantools, their truth
files aligned, and ``hydrotwin replay --fast`` of each reaches the verdict its README promises."""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from hydrotwin.adapters.can.layout import DBC_PATH
from hydrotwin.adapters.cli.main import main
from hydrotwin.adapters.rig.truth_file import read_truth

REC = Path(__file__).resolve().parents[1] / "recordings"
START = 1_800_000_000.0
DURATION = {"nominal": 45.0, "seal-failure": 70.0, "sensor-faults": 100.0,
            "cooler-failure": 75.0, "pump-wear": 75.0}
ALARM_KINDS = {"leakage", "efficiency", "over_temperature", "over_pressure"}

pytestmark = pytest.mark.slow


def _replay(name: str, tmp_path: Path) -> tuple[dict, list[dict]]:
    ev, sm = tmp_path / f"{name}.events.jsonl", tmp_path / f"{name}.summary.json"
    assert main(["replay", str(REC / f"{name}.log.gz"), "--fast", "--quiet",
                 "--events", str(ev), "--summary", str(sm)]) == 0
    events = [json.loads(ln) for ln in ev.read_text().splitlines() if ln.strip()]
    return json.loads(sm.read_text()), events


def _raised(events, kind=None):
    return [e for e in events if e["state"] == "raised" and (kind is None or e["kind"] == kind)]


@pytest.mark.parametrize("name", sorted(DURATION))
def test_recording_read_by_python_can_and_cantools(name):
    path = REC / f"{name}.log.gz"
    assert path.stat().st_size < 2.5e6
    db = cantools.database.load_file(str(DBC_PATH))
    n = 0
    first = last = None
    for i, m in enumerate(can.LogReader(str(path))):
        n += 1
        first = first if first is not None else m.timestamp
        last = m.timestamp
        if i % 997 == 0 and m.dlc == 8:
            d = db.decode_message(m.arbitration_id, bytes(m.data))
            assert "seq" in d and "status" in d
    samples = int(DURATION[name] * 1000)
    assert first == pytest.approx(START) and last == pytest.approx(START + DURATION[name] - 1e-3)
    if name != "sensor-faults":  # that one loses some HYD_MOTION frames on purpose
        assert n == 2 * samples + samples // 10
    truth = read_truth(REC / f"{name}.truth.csv.gz")
    assert np.array_equal(truth["seq"], np.arange(0, samples, 100))
    with gzip.open(REC / f"{name}.truth.csv.gz", "rt") as f:
        assert f.readline().startswith("t_s,seq,")


def test_nominal_no_alarm(tmp_path):
    s, events = _replay("nominal", tmp_path)
    a = s["actuators"]["node1"]
    assert s["samples"] == 45_000 and s["rejected"] == {}
    assert events == [] and not a.get("alarms")
    assert 0.8 < a["leak_coeff_40c"] / a["baseline_leak_coeff_40c"] < 1.25


def test_seal_failure_leakage_alarm_after_60_s(tmp_path):
    s, events = _replay("seal-failure", tmp_path)
    leak = _raised(events, "leakage")
    assert leak and {e["severity"] for e in leak} == {"warning", "alarm"}
    assert all(60.0 < e["t"] - START < 70.0 for e in leak)
    assert _raised(events) == leak  # nothing else
    a = s["actuators"]["node1"]
    assert a["leak_coeff_40c"] / a["baseline_leak_coeff_40c"] > 10


def test_sensor_faults_flagged_without_false_alarms(tmp_path):
    s, events = _replay("sensor-faults", tmp_path)
    faults = _raised(events, "sensor_fault")
    assert {e["sensor"] for e in faults} >= {"p_cyl", "q_pump", "t_oil", "x"}
    assert not [e for e in _raised(events) if e["kind"] in ALARM_KINDS]
    assert s["rejected"].get("seq_skip", 0) > 0  # the lost HYD_MOTION frames at 92-97 s


def test_cooler_failure_temperature_verdict(tmp_path):
    # recordings/scenarios/cooler-failure.toml: oil from 53 C, cooler lost at 10 s
    s, events = _replay("cooler-failure", tmp_path)
    truth = read_truth(REC / "cooler-failure.truth.csv.gz")
    t, t_oil = truth["t_s"], truth["t_oil_c"]
    assert truth["cooler_factor"][t < 9.9].min() == 1 and truth["cooler_factor"][t > 10.1].max() == 0
    (hot,) = _raised(events, "over_temperature")
    t55 = float(t[np.flatnonzero(t_oil > 55.0)[0]])
    assert hot["severity"] == "warning" and abs(hot["t"] - START - t55) <= 2.0
    assert not _raised(events, "leakage") and not _raised(events, "efficiency")


def test_pump_wear_efficiency_verdict(tmp_path):
    # recordings/scenarios/pump-wear.toml: the built-in wear, over 40 s from t = 10 s
    s, events = _replay("pump-wear", tmp_path)
    truth = read_truth(REC / "pump-wear.truth.csv.gz")
    t, w = truth["t_s"], truth["pump_wear_factor"]
    assert w[t < 10].max() == 1 and w[-1] == pytest.approx(2.214)
    (eff,) = _raised(events, "efficiency")
    assert 20.0 < eff["t"] - START < 60.0
    assert not _raised(events, "leakage") and s["rejected"] == {}
