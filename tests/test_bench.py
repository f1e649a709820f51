"""The virtual test bench end to end: real python-can virtual bus, real Zenoh on loopback,
recordings read back with python-can / cantools, truth file alignment, sensor and frame faults."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import cantools
import numpy as np
import pytest

from hydrotwin.adapters.rig.runner import Bench, CanEncoder, ZenohEncoder, dbc_resolutions, run_bench
from hydrotwin.adapters.can.assembler import SampleAssembler
from hydrotwin.adapters.can.codec import encode_drive, encode_motion, encode_pressure
from hydrotwin.adapters.can.layout import DBC_PATH
from hydrotwin.adapters.cli.main import main
from hydrotwin.adapters.zenoh.jsonl_recording import read_recording as read_jsonl
from hydrotwin.adapters.rig.truth_file import read_truth
from hydrotwin.adapters.zenoh.telemetry import TelemetryDecoder, ZenohTelemetrySource
from hydrotwin.twin.params import ConfigError
from hydrotwin.twin.sample import SENSOR_BITS, SENSORS, Sample
from hydrotwin.twin.plant.scenario import parse_scenario
from hydrotwin.adapters.rig.scenario_files import load_builtin
from hydrotwin.twin.plant.sensor_faults import faults_of, parse_sensor_faults
from zenoh_util import free_port

START = 1_700_000_000.0
CYCLE = """
[[phase]]
kind = "lift"
duration_s = 2.2
[[phase]]
kind = "hold"
duration_s = 2.0
[[phase]]
kind = "lower"
duration_s = 6.5
[[phase]]
kind = "idle"
duration_s = 2.0
"""
FAULTS = """
[[sensor_fault]]
kind = "stuck"
sensor = "q_pump"
start_s = 1.0
duration_s = 1.0

[[sensor_fault]]
kind = "dropout"
sensor = "p_cyl"
start_s = 2.5
duration_s = 0.5

[[sensor_fault]]
kind = "dropout"
sensor = "t_oil"
start_s = 3.0
duration_s = 0.3

[[sensor_fault]]
kind = "lost_frames"
message = "motion"
start_s = 4.0
duration_s = 0.5
fraction = 0.2

[[sensor_fault]]
kind = "wrong_length"
message = "pressure"
start_s = 5.0
duration_s = 0.5
count = 4
"""
# noise (1 sigma, SI) of default_specs, for "within noise" checks: (column, truth key, sigma, rel)
TOL = {"p_pump_pa": ("p_pump_bar", 1e5, 0.625e5, 0.0), "x_m": ("x_m", 1.0, 0.05e-3, 0.0),
       "q_pump_m3_per_s": ("q_pump_lpm", 1e-3 / 60, 0.0, 0.01), "t_oil_c": ("t_oil_c", 1.0, 0.1, 0.0)}


def scenario_file(tmp_path: Path, duration_s: float = 6.0, faults: str = FAULTS) -> Path:
    p = tmp_path / "faulty.toml"
    p.write_text(f"duration_s = {duration_s}\n" + CYCLE + faults)
    return p


def receive_all(bus: can.BusABC) -> list[can.Message]:
    out = []
    while (m := bus.recv(0.2)) is not None:
        out.append(m)
    return out


def check_within_noise(samples: list[Sample], truth: dict[str, np.ndarray], skip=lambda s: False) -> int:
    """Samples (their unwrapped seq = position) against the truth rows at the same seq."""
    row_of = {int(s): i for i, s in enumerate(truth["seq"])}
    checked = 0
    for seq, smp in enumerate(samples):
        i = row_of.get(seq)
        if i is None or skip(smp):
            continue
        for attr, (col, f, sig, rel) in TOL.items():
            true = truth[col][i] * f
            v = getattr(smp, attr)
            if attr == "x_m":
                true = max(true, 0.0)  # the sensor range starts at the bottom stop
            assert abs(v - true) <= 5 * (sig + rel * abs(true)) + 0.011 * f * (1 if attr != "x_m" else 1e-3), \
                (seq, attr, v, true)
        checked += 1
    return checked


# ---------------------------------------------------------------------------------- encoding

def test_vectorised_can_encoding_matches_codec():
    bench = Bench(scenario=load_builtin("nominal"), seed=3)
    chunk = bench.next_chunk(200)
    chunk.values[5, 1] = math.nan  # a dropout
    chunk.faulty[5, 1] = True
    chunk.values[7, 5] = math.nan  # valve: no status bit, sent as 0
    msgs, rows = CanEncoder(node=5, start_time=START).encode(chunk)
    by_row: dict[int, list[can.Message]] = {}
    for m, r in zip(msgs, rows):
        by_row.setdefault(r, []).append(m)
    for i in range(200):
        v = chunk.values[i]
        fault = sum(SENSOR_BITS[n] for j, n in enumerate(SENSORS) if chunk.faulty[i, j])
        s = Sample(START + chunk.t_s[i], int(chunk.seq[i]), *v.tolist(), fault=fault)
        want = [encode_pressure(s, 5), encode_motion(s, 5)]
        if chunk.drive[i]:
            want.insert(0, encode_drive(s, 5, int(chunk.seq[i]) // 10))
        got = by_row[i]
        assert [(m.arbitration_id, bytes(m.data), m.timestamp) for m in got] == \
               [(m.arbitration_id, bytes(m.data), m.timestamp) for m in want]


def test_resolutions_come_from_the_dbc():
    db = cantools.database.load_file(str(DBC_PATH))
    res = dbc_resolutions()
    assert res["p_pump_pa"] == pytest.approx(db.get_message_by_name("HYD_PRESSURE").get_signal_by_name("p_pump").scale * 1e5)
    assert res["n_shaft_rad_per_s"] == pytest.approx(0.25 * 2 * math.pi / 60)
    assert res["valve_cmd"] == pytest.approx(0.01)
    assert res["tq_shaft_nm"] == pytest.approx(0.01)
    # readings are quantised to them
    chunk = Bench(seed=1).next_chunk(100)
    for j, name in enumerate(SENSORS):
        q = chunk.values[:, j] / res[name]
        assert np.allclose(q, np.round(q), atol=1e-6), name


def test_chunking_does_not_change_the_stream():
    a = Bench(scenario=load_builtin("sensor-faults"), seed=9)
    b = Bench(scenario=load_builtin("sensor-faults"), seed=9)
    ca = list(a.chunks(1.0, chunk_s=0.05))
    cb = list(b.chunks(1.0, chunk_s=0.5))
    va = np.vstack([c.values for c in ca])
    vb = np.vstack([c.values for c in cb])
    assert va.shape == (1000, len(SENSORS))
    # plant sub-steps are the same; the sensor noise streams are the same per sensor
    np.testing.assert_allclose(va, vb, rtol=0, atol=1e-9)
    assert np.array_equal(np.concatenate([c.seq for c in ca]), np.arange(1000))


# ---------------------------------------------------------------------------------- CAN

def test_bench_to_virtual_can_matches_truth(tmp_path, capsys):
    truth_path = tmp_path / "truth.csv"
    rx = can.Bus(interface="virtual", channel="bench-t1", receive_own_messages=False)
    try:
        rc = main(["bench", "--scenario", "nominal", "--to", "can:virtual:bench-t1", "--node", "3",
                   "--fast", "--duration", "3", "--seed", "4", "--truth", str(truth_path),
                   "--start-time", str(START)])
        assert rc == 0
        msgs = receive_all(rx)
    finally:
        rx.shutdown()
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert "3000 samples, 6300 frames, 0 dropped by fault" in line
    asm = SampleAssembler(3)
    samples = list(asm.feed_all(msgs))
    assert len(samples) == 3000
    assert set(asm.rejects) <= {"drive_missing"} and not asm.rejects["drive_missing"]
    assert [s.seq for s in samples] == [i % 256 for i in range(3000)]
    assert samples[0].t_s == pytest.approx(START) and samples[-1].t_s == pytest.approx(START + 2.999)
    truth = read_truth(truth_path)
    assert len(truth["seq"]) == 300 and np.array_equal(truth["seq"], np.arange(0, 3000, 10))
    assert np.allclose(truth["t_s"], truth["seq"] * 1e-3)
    assert check_within_noise(samples, truth) == 300


def test_bench_to_log_file_read_by_python_can(tmp_path):
    out = tmp_path / "bench.log"
    assert main(["bench", "--to", str(out), "--fast", "--duration", "2", "--start-time", str(START),
                 "--truth", str(tmp_path / "t.csv.gz")]) == 0
    msgs = list(can.LogReader(str(out)))
    assert len(msgs) == 2000 * 2 + 200
    ids = [m.arbitration_id for m in msgs]
    assert ids[:3] == [0x381, 0x181, 0x281]
    assert msgs[-1].timestamp == pytest.approx(START + 1.999, abs=1e-6)
    db = cantools.database.load_file(str(DBC_PATH))
    truth = read_truth(tmp_path / "t.csv.gz")
    press = [m for m in msgs if m.arbitration_id == 0x181]
    for i in range(0, 2000, 10):
        d = db.decode_message(0x181, bytes(press[i].data))
        assert d["seq"] == i % 256
        row = i // 10
        assert abs(d["p_pump"] - max(truth["p_pump_bar"][row], 0)) < 5 * 0.625 + 0.01


def test_same_seed_same_recording_bytes(tmp_path):
    def run(name, seed):
        p = tmp_path / name
        assert main(["bench", "--scenario", "sensor-faults", "--to", str(p), "--fast", "--duration", "1.5",
                     "--seed", str(seed), "--start-time", "1000000000"]) == 0
        return p.read_bytes()

    a, b, c = run("a.log", 7), run("b.log", 7), run("c.log", 8)
    assert a == b
    assert a != c


# ---------------------------------------------------------------------------------- faults

def test_sensor_and_frame_faults_seen_by_the_can_assembler(tmp_path, capsys):
    scen = scenario_file(tmp_path)
    truth_path = tmp_path / "truth.csv"
    rx = can.Bus(interface="virtual", channel="bench-t2")
    try:
        assert main(["bench", "--scenario", str(scen), "--to", "can:virtual:bench-t2", "--fast",
                     "--truth", str(truth_path), "--start-time", str(START), "--seed", "2"]) == 0
        msgs = receive_all(rx)
    finally:
        rx.shutdown()
    line = capsys.readouterr().err.strip().splitlines()[-1]
    dropped = int(line.split(" dropped by fault")[0].rsplit(" ", 1)[1])
    assert 0.1 * 500 < dropped < 0.3 * 500  # 20 % of 500 motion frames
    assert ", 4 wrong length" in line
    asm = SampleAssembler(1)
    samples = list(asm.feed_all(msgs))
    assert len(samples) == 6000  # lost motion / bad pressure frames leave half samples
    assert asm.rejects["wrong_length"] == 4
    assert asm.rejects["seq_skip"] == dropped + 4  # each missing frame is a gap in its stream
    assert asm.rejects["half_sample"] == dropped + 4
    t = np.array([s.t_s - START for s in samples])

    def window(a, b):
        return [s for s, ts in zip(samples, t) if a - 1e-7 <= ts < b - 1e-7]

    # stuck: the flow reading frozen at its last value before the fault, no fault bit
    stuck = [s.q_pump_m3_per_s for s in window(1.0, 2.0)]
    before = window(0.999, 1.0)[0].q_pump_m3_per_s
    assert len(stuck) == 1000 and set(stuck) == {before}
    assert not any(s.fault for s in window(1.0, 2.0))
    assert len(set(s.q_pump_m3_per_s for s in window(2.0, 2.5))) > 10  # noisy again
    # dropout: NaN with the sensor's fault bit, on the receiving side
    drop = window(2.5, 3.0)
    assert all(math.isnan(s.p_cyl_pa) and s.fault & SENSOR_BITS["p_cyl_pa"] for s in drop)
    assert not any(math.isnan(s.p_cyl_pa) for s in window(2.0, 2.5) + window(3.0, 3.5))
    # a drive sensor's dropout covers its 100 Hz readings (and the samples holding them)
    tdrop = window(3.0, 3.3)
    assert all(math.isnan(s.t_oil_c) and s.fault & SENSOR_BITS["t_oil_c"] for s in tdrop)
    assert all(math.isfinite(s.t_oil_c) for s in window(3.3, 4.0))
    # elsewhere within noise of the truth (the lost / bad-length windows are half samples)
    truth = read_truth(truth_path)
    n = check_within_noise(samples, truth, skip=lambda s: bool(s.fault) or any(
        math.isnan(getattr(s, a)) for a in TOL) or 1.0 <= s.t_s - START < 2.0)
    assert n >= 400  # 600 rows less the stuck, dropout and lost-frame ones


def test_frame_faults_on_zenoh_jsonl(tmp_path, capsys):
    scen = scenario_file(tmp_path)
    out = tmp_path / "z.jsonl"
    assert main(["bench", "--scenario", str(scen), "--to", str(out), "--fast",
                 "--start-time", str(START)]) == 0
    line = capsys.readouterr().err.strip().splitlines()[-1]
    dropped = int(line.split(" dropped by fault")[0].rsplit(" ", 1)[1])
    recs, damage = read_jsonl(out)
    assert not damage
    d = TelemetryDecoder()
    got = [s for r in recs for s in d.decode_record(r)]
    assert d.rejected == {"invalid_json": 4}  # the wrong-length samples' messages
    assert len(got) == 6000 - dropped - 4
    assert all(s.actuator == "bench/arm" for s in got)
    seqs = [s.seq for s in got]
    assert seqs == sorted(seqs) and seqs[-1] == 5999
    # rt of each record is its sample's time stamp
    assert all(abs(r.rt - s.t_s) < 1e-6 for r, s in zip(recs, got[:100]))
    drop = [s for s in got if 2.5 <= s.seq * 1e-3 < 3.0]
    assert all(math.isnan(s.p_cyl_pa) and s.fault & SENSOR_BITS["p_cyl_pa"] for s in drop)


def test_frame_faults_in_binary_batches(tmp_path, capsys):
    """The same faults sent as binary batches of 20: a wrong-length message is cut short and
    rejected whole by its size; the lost and dropped-out samples are those of the JSON run."""
    scen = scenario_file(tmp_path)
    got = {}
    for layout in ("rows", "binary"):
        out = tmp_path / f"{layout}.jsonl"
        assert main(["bench", "--scenario", str(scen), "--to", str(out), "--fast", "--batch", "20",
                     "--batch-layout", layout, "--start-time", str(START)]) == 0
        assert ", 4 wrong length" in capsys.readouterr().err.strip().splitlines()[-1]
        recs, damage = read_jsonl(out)
        assert not damage
        d = TelemetryDecoder()
        got[layout] = ([s for r in recs for s in d.decode_record(r)], d.rejected)
    assert got["rows"][1] == {"invalid_json": 4} and got["binary"][1] == {"wrong_size": 4}
    assert [repr(s) for s in got["rows"][0]] == [repr(s) for s in got["binary"][0]]
    assert 5000 < len(got["binary"][0]) < 6000 - 4


def test_bad_sensor_fault_table_is_one_line_error(tmp_path, capsys):
    scen = scenario_file(tmp_path, faults='[[sensor_fault]]\nkind = "spikes"\nsensor = "p_pump"\n'
                         'start_s = 1\nduration_s = 2\nmagnitude_mm = 5\nrate_hz = 3\n')
    rc = main(["bench", "--scenario", str(scen), "--to", str(tmp_path / "x.log"), "--fast"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1
    assert "faulty.toml" in err and "sensor_fault[0].magnitude_mm" in err and "pressure" in err
    assert not (tmp_path / "x.log").exists()
    for bad, key in [({"kind": "stuck", "sensor": "p_pump", "start_s": 1}, "duration_s"),
                     ({"kind": "lost_frames", "message": "motion", "start_s": 1, "duration_s": 1,
                       "fraction": 1.5}, "fraction"),
                     ({"kind": "lost_frames", "message": "accel", "start_s": 1, "duration_s": 1,
                       "count": 1}, "message"),
                     ({"kind": "melt", "sensor": "x", "start_s": 1, "duration_s": 1}, "kind"),
                     ({"kind": "dropout", "sensor": "x", "start_s": 1, "duration_s": 1, "rate": 2}, "rate")]:
        with pytest.raises(ConfigError, match=rf"^f\.toml: sensor_fault\[0\]\.{key}: "):
            parse_sensor_faults([bad], "f.toml")


def test_sensor_faults_scenario_spreads_its_faults():
    sc = load_builtin("sensor-faults")
    values, frames = faults_of(sc)
    assert 150 <= sc.duration_s <= 210
    kinds = sorted((f.kind, f.sensor) for f in values)
    assert kinds == sorted([("dropout", "p_cyl_pa"), ("stuck", "q_pump_m3_per_s"), ("spikes", "p_pump_pa"),
                            ("stuck", "t_oil_c"), ("dropout", "x_m"), ("bias_drift", "p_tank_pa")])
    assert sorted((f.kind, f.message) for f in frames) == [("lost_frames", "motion"), ("wrong_length", "pressure")]
    spans = sorted((f.start_s, f.start_s + f.duration_s) for f in (*values, *frames))
    for (a0, a1), (b0, b1) in zip(spans, spans[1:]):
        assert b0 - a1 > 10.0
    assert sc.duration_s - spans[-1][1] > 10.0 and spans[0][0] > 10.0
    spikes = next(f for f in values if f.kind == "spikes")
    assert (spikes.magnitude, spikes.rate_hz, spikes.duration_s) == (50e5, 20.0, 5.0)


def test_spikes_and_bias_drift_in_the_readings():
    text = "duration_s = 4\n" + CYCLE + """
[[sensor_fault]]
kind = "spikes"
sensor = "p_tank"
start_s = 0.5
duration_s = 2.0
magnitude_bar = 50
rate_hz = 20
[[sensor_fault]]
kind = "bias_drift"
sensor = "x"
start_s = 2.5
duration_s = 1.0
magnitude_mm = 10
"""
    bench = Bench(scenario=parse_scenario(text, "s.toml"), seed=5)
    chunks = list(bench.chunks())
    v = np.vstack([c.values for c in chunks])
    tr = np.concatenate([c.truth["x_m"] for c in chunks])
    pt = v[:, SENSORS.index("p_tank_pa")]
    spikes = np.flatnonzero(pt > 20e5)
    assert 20 <= len(spikes) <= 65  # 40 expected (half of them negative, clipped at 0 bar)
    assert np.all((spikes >= 500) & (spikes < 2500))
    x = v[:, SENSORS.index("x_m")]
    err = x[3400:3500] - np.maximum(tr[3400:3500], 0)
    assert 8e-3 < err.mean() < 10.2e-3  # drifting bias, near its end value
    assert abs((x[:2400] - np.maximum(tr[:2400], 0)).mean()) < 0.1e-3


# ---------------------------------------------------------------------------------- Zenoh

def test_bench_to_zenoh_decoded_by_telemetry_source(tmp_path, capsys):
    ep = f"tcp/127.0.0.1:{free_port()}"
    from hydrotwin.adapters.zenoh.session import SessionOptions
    truth_path = tmp_path / "t.csv"
    with ZenohTelemetrySource(SessionOptions(listen=(ep,)), "hydraulics/**") as src:
        rc = main(["bench", "--to", "zenoh:hydraulics/**", "--actuator", "m7/boom", "--fast",
                   "--duration", "2", "--batch", "10", "--zenoh-mode", "client",
                   "--zenoh-connect", ep, "--wait-subscriber", "10", "--truth", str(truth_path),
                   "--record", str(tmp_path / "rec.jsonl")])
        assert rc == 0
        recs = []
        while len(recs) < 200 and (r := src.recv(5.0)) is not None:
            recs.append(r)
    assert "2000 samples, 200 messages" in capsys.readouterr().err
    assert len(recs) == 200 and {r.key for r in recs} == {"hydraulics/m7/boom/telemetry"}
    d = TelemetryDecoder()
    got = [s for r in recs for s in d.decode_record(r)]
    assert d.rejected_total == 0 and [s.seq for s in got] == list(range(2000))
    truth = read_truth(truth_path)
    assert check_within_noise(got, truth) == 200
    # drive fields repeat the last 100 Hz reading between readings
    assert all(got[i].t_oil_c == got[i - i % 10].t_oil_c for i in range(2000))
    # the recording holds the same payloads
    rec, damage = read_jsonl(tmp_path / "rec.jsonl")
    assert not damage and [r.payload for r in rec] == [r.payload for r in recs]


def test_zenoh_key_rules():
    from hydrotwin.adapters.address import parse_address
    from hydrotwin.adapters.cli.commands.bench_cmd import zenoh_key
    from hydrotwin.adapters.errors import UserError
    assert zenoh_key(parse_address("zenoh:hydraulics/x/y/telemetry"), None) == "hydraulics/x/y/telemetry"
    assert zenoh_key(parse_address("zenoh:hydraulics/*/*/telemetry"), None) == "hydraulics/bench/arm/telemetry"
    with pytest.raises(UserError):
        zenoh_key(parse_address("zenoh:other/**"), "m1/a")


# ---------------------------------------------------------------------------------- library, signals

def test_library_run_paced_and_stop():
    import threading
    bench = Bench(seed=1)
    got = []
    stop = threading.Event()

    def sink(msg):
        got.append(msg)
        if len(got) >= 630:
            stop.set()

    stats = run_bench(bench, CanEncoder(1, 0.0), [sink], duration_s=10.0, speed=20.0, stop=stop)
    assert stop.is_set() and 200 <= stats.samples < 10000
    assert stats.frames == len(got) and len(stats.lateness_s) >= stats.samples - 1
    z = ZenohEncoder("hydraulics/a/b/telemetry", batch=7)
    items = []
    stats = run_bench(Bench(seed=1), z, [items.append], duration_s=0.1, speed=None)
    assert stats.samples == 100 and len(items) == 15  # 14 full batches + the rest
    assert sum(len(TelemetryDecoder().decode(k, p)) for _, k, p in items) == 100


def test_sigterm_stops_cleanly_and_flushes(tmp_path):
    out, truth = tmp_path / "rt.log", tmp_path / "rt.csv.gz"
    env = dict(os.environ)
    p = subprocess.Popen([sys.executable, "-m", "hydrotwin", "bench", "--to", str(out),
                          "--truth", str(truth), "--duration", "60"],
                         stderr=subprocess.PIPE, text=True, env=env, cwd=str(Path(__file__).parents[1]))
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and not (out.exists() and out.stat().st_size > 1000):
        time.sleep(0.1)
    time.sleep(0.5)
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=30)
    assert p.returncode == 0, err
    assert "(stopped)" in err and "lateness p99" in err
    msgs = list(can.LogReader(str(out)))
    t = read_truth(truth)
    assert len(msgs) > 100 and len(t["seq"]) > 5
    asm = SampleAssembler(1)
    n = len(list(asm.feed_all(msgs)))
    assert n >= 50 and asm.rejects["seq_skip"] == 0


def test_column_batches_carry_the_same_samples(tmp_path):
    """``bench --batch-layout columns`` and ``binary``: the same samples as the arrays of
    objects (the same plant, seed and sensor faults) to the last bit; columns in half the
    bytes."""
    files = {}
    for layout in ("rows", "columns", "binary"):
        files[layout] = tmp_path / f"{layout}.jsonl"
        r = subprocess.run([sys.executable, "-m", "hydrotwin", "bench", "--fast", "--to", str(files[layout]),
                            "--batch", "20", "--batch-layout", layout, "--duration", "18", "--scenario",
                            "sensor-faults", "--start-time", "1800000000"], capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
    decoded = {}
    for layout, f in files.items():
        d = TelemetryDecoder()
        records, damage = read_jsonl(f)
        assert not damage
        cols = [d.decode_columns(rec.key, rec.payload) for rec in records]
        assert d.rejected_total == 0 and all(c is not None for c in cols)
        decoded[layout] = [np.concatenate([getattr(c, a) for c in cols]) for a in ("seq", "t_s", "values", "faulty")]
    assert decoded["rows"][0].size == 18000 and decoded["rows"][3].any()  # the 15-17 s dropout
    for other in ("columns", "binary"):
        for x, y in zip(decoded["rows"], decoded[other]):
            assert x.dtype == y.dtype and np.array_equal(x, y, equal_nan=True)
    assert files["columns"].stat().st_size < 0.6 * files["rows"].stat().st_size


@pytest.mark.parametrize("opts", [["--batch", "10"], ["--batch-layout", "columns"]])
def test_batch_options_are_for_zenoh(opts, tmp_path, capsys):
    rc = main(["bench", "--to", str(tmp_path / "x.log"), "--fast", "--duration", "1", *opts])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and "for Zenoh outputs" in err
    assert not (tmp_path / "x.log").exists()
