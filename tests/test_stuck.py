"""Sensor faults say what they are: stuck respects a reading's resolution and noise, and the
message names the cause (flagged by the sender, stuck, dropped out).

Streams here are built like the DBC contract's: 1 kHz samples, the drive channels (oil
temperature, shaft speed and torque) from 100 Hz frames held over ten samples, every value
quantised to its signal's resolution (``adapters/can/hydrotwin.dbc``).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from hydrotwin.twin.blocks import CH, N_CH, BlockBuilder, BlockConfig
from hydrotwin.twin.envelope import EnvelopeMonitor
from hydrotwin.twin.params import EfficiencyMap, Fluid

RPM = 2 * math.pi / 60
T0 = 1.8e9


def stream(seconds: float, seed: int = 0, speed_noise_rpm: float = 0.5):
    """(seq, t, values): a healthy machine at constant load, 1 kHz."""
    rng = np.random.default_rng(seed)
    n = int(seconds * 1000)
    nd = n // 10 + 1
    v = np.full((n, N_CH), np.nan)

    def q(x, lsb):
        return np.round(x / lsb) * lsb

    # a governed drive: 1500 rpm +- 0.5 rpm (uniform) at the DBC's 0.25 rpm resolution
    v[:, CH["n_shaft_rad_per_s"]] = np.repeat(
        q(1500 + rng.uniform(-speed_noise_rpm, speed_noise_rpm, nd), 0.25) * RPM, 10)[:n]
    v[:, CH["t_oil_c"]] = np.repeat(q(40 + rng.normal(0, 0.1, nd), 0.01), 10)[:n]
    v[:, CH["tq_shaft_nm"]] = np.repeat(q(60 + rng.normal(0, 0.2, nd), 0.01), 10)[:n]
    v[:, CH["p_pump_pa"]] = q(150e5 + rng.normal(0, 0.6e5, n), 1e3)
    v[:, CH["p_cyl_pa"]] = q(120e5 + rng.normal(0, 0.6e5, n), 1e3)
    v[:, CH["x_m"]] = q(0.2 + rng.normal(0, 0.05e-3, n), 1e-5)
    v[:, CH["q_pump_m3_per_s"]] = q((40 + rng.normal(0, 0.4, n)) / 60000, 0.01 / 60000)
    return np.arange(n), T0 + np.arange(n) * 1e-3, v


def run_blocks(seq, t, v, f=None, chunk=1000, config=None):
    b = BlockBuilder(config or BlockConfig())
    out = []
    for i in range(0, len(seq), chunk):
        sl = slice(i, i + chunk)
        out += b.feed(seq[sl], t[sl], v[sl], None if f is None else f[sl])
    return out + b.flush(), b


def sensor_events(blocks):
    mon = EnvelopeMonitor("a", EfficiencyMap(), Fluid())
    ev = []
    for b in blocks:
        ev += [e for e in mon.update(b, None, math.nan) if e.kind == "sensor_fault"]
    return ev


def longest_repeat_run(x: np.ndarray) -> int:
    """Longest run of equal consecutive values."""
    change = np.flatnonzero(np.diff(x) != 0)
    edges = np.concatenate([[-1], change, [len(x) - 1]])
    return int(np.diff(edges).max())


def test_a_governed_drive_moving_within_a_few_lsb_is_alive():
    seq, t, v = stream(400.0)
    # the data holds the runs that made the old rule (7 equal drive readings, 65 ms) cry stuck
    readings = v[::10, CH["n_shaft_rad_per_s"]]
    assert longest_repeat_run(readings) * 10 - 1 > 65  # ms unchanged, over the old 65 ms
    blocks, builder = run_blocks(seq, t, v)
    assert not any(b.faulty.any() for b in blocks)
    assert sensor_events(blocks) == []
    # what it learned: the speed repeats about one reading in five (0.25 rpm of a 1 rpm spread)
    assert 0.15 < builder.repeat_rate()[CH["n_shaft_rad_per_s"]] < 0.3


# a quiet reading (many LSB of noise) is caught within 100 ms; the coarse governed speed, which
# repeats one reading in five when healthy, needs 15 equal readings (0.2158^14 < 1e-9): 150 ms
@pytest.mark.parametrize("name, at_s, within_s", [("t_oil_c", 120.0, 0.1), ("q_pump_m3_per_s", 90.0, 0.1),
                                                  ("n_shaft_rad_per_s", 150.0, 0.17)])
def test_a_frozen_sensor_is_caught_and_named_stuck(name, at_s, within_s):
    seq, t, v = stream(200.0, seed=3)
    k = CH[name]
    i0, i1 = int(at_s * 1000), int((at_s + 3.0) * 1000)
    v[i0:i1, k] = v[i0, k]
    blocks, _ = run_blocks(seq, t, v)
    ev = sensor_events(blocks)
    raised = [e for e in ev if e.state == "raised"]
    assert len(raised) == 1 and raised[0].sensor == name.rsplit("_", 1)[0].replace("_rad_per", "").replace("_m3_per", "")
    assert raised[0].message.endswith(" stuck")
    assert 0 < raised[0].t - T0 - at_s <= within_s
    assert [e.state for e in ev] == ["raised", "cleared"]


def test_a_stuck_stretch_inside_a_block_is_reported_stuck_not_sender_flagged():
    seq, t, v = stream(30.0, seed=4)
    k = CH["q_pump_m3_per_s"]
    # 36 ms frozen, from 2 ms into a block to 18 ms into the next: stuck on a few samples of
    # the second block only, moving again before its end, no status bit anywhere
    i0 = 20_000 + 2
    v[i0:i0 + 36, k] = v[i0, k]
    blocks, _ = run_blocks(seq, t, v)
    hit = [b for b in blocks if b.faulty[k]]
    assert len(hit) == 1 and not hit[0].stuck[k] and not hit[0].flagged[k] and hit[0].stuck_any[k]
    (ev,) = [e for e in sensor_events(blocks) if e.state == "raised"]
    assert ev.message == "q_pump stuck"


def test_the_sender_flag_and_a_dropout_are_named_as_such():
    seq, t, v = stream(30.0, seed=5)
    f = np.zeros(v.shape, dtype=bool)
    kp, kx = CH["p_cyl_pa"], CH["x_m"]
    f[5000:5200, kp] = True  # the sender's status bit (the decoder gives NaN with it)
    v[5000:5200, kp] = np.nan
    v[15000:15300, kx] = np.nan  # no reading and no bit for 0.3 s: dropped out
    blocks, _ = run_blocks(seq, t, v, f)
    raised = {e.sensor: e for e in sensor_events(blocks) if e.state == "raised"}
    assert set(raised) == {"p_cyl", "x"}
    assert raised["p_cyl"].message == "p_cyl flagged by the sender"
    assert raised["x"].message == "x dropped out"
    # the dropout is raised once dropout_samples samples have had no reading
    assert raised["x"].t - T0 == pytest.approx(15.0 + BlockConfig().dropout_samples / 1000, abs=0.021)


def test_lost_frames_are_not_a_dropout():
    seq, t, v = stream(60.0, seed=6)
    rng = np.random.default_rng(1)
    lost = rng.random(len(seq)) < 0.1  # 10 % of the motion frames lost: x, q, valve missing
    v[lost, CH["x_m"]] = np.nan
    v[lost, CH["q_pump_m3_per_s"]] = np.nan
    lost_d = np.repeat(rng.random(len(seq) // 10 + 1) < 0.1, 10)[:len(seq)]  # and 10 % of drive frames
    for name in ("t_oil_c", "n_shaft_rad_per_s", "tq_shaft_nm"):
        v[lost_d, CH[name]] = np.nan
    blocks, _ = run_blocks(seq, t, v)
    assert sensor_events(blocks) == []


def test_blocks_and_their_causes_do_not_depend_on_chunking():
    seq, t, v = stream(40.0, seed=7)
    v[12_000:12_200, CH["t_oil_c"]] = v[12_000, CH["t_oil_c"]]
    v[20_000:20_050, CH["q_pump_m3_per_s"]] = v[20_000, CH["q_pump_m3_per_s"]]
    v[30_000:30_400, CH["p_pump_pa"]] = np.nan
    ref, _ = run_blocks(seq, t, v, chunk=len(seq))
    rng = np.random.default_rng(0)
    cuts = np.sort(rng.choice(np.arange(1, len(seq)), 300, replace=False))
    b = BlockBuilder()
    got = []
    for lo, hi in zip(np.concatenate([[0], cuts]), np.concatenate([cuts, [len(seq)]])):
        got += b.feed(seq[lo:hi], t[lo:hi], v[lo:hi])
    got += b.flush()
    assert len(got) == len(ref)
    for a, r in zip(got, ref):
        for name in ("faulty", "stuck", "flagged", "stuck_any", "dropped"):
            assert np.array_equal(getattr(a, name), getattr(r, name)), name
        assert np.array_equal(a.mean, r.mean, equal_nan=True)
    assert any(r.stuck_any.any() for r in ref) and any(r.dropped.any() for r in ref)
