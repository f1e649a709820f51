"""A machine's own layout decoded: real cantools databases, real python-can virtual buses.

J1939 priority and source address, units, rates read from the data, no counters (jitter, lost
frames, reordering), other traffic, multiplexed signals, CAN FD, TWIN_STATE out."""

from __future__ import annotations

import math
from pathlib import Path

import can
import numpy as np
import pytest
from dbc_util import DBC_HEAD

from hydrotwin.adapters.can.machine import load_machine
from hydrotwin.adapters.can.machine_decoder import MachineDecoder, frame_arrays, pgn_of
from hydrotwin.adapters.can.machine_encoder import twin_state_frame
from hydrotwin.twin.sample import SENSORS

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "configs" / "example-j1939.toml"
COL = {n: i for i, n in enumerate(SENSORS)}


@pytest.fixture(scope="module")
def machine():
    return load_machine(EXAMPLE)


def j1939_id(pgn: int, sa: int, priority: int = 6) -> int:
    return (priority << 26) | (pgn << 8) | sa


def frames(machine, duration_s=3.0, fast_hz=100, slow_hz=10, sa=0x21, t0=100.0, jitter_s=0.0,
           priority=None, seed=0, drop=(), swap=()):
    """Messages of the example machine with physical values that ramp, plus the expected ones."""
    db = machine.db
    rng = np.random.default_rng(seed)
    out = []
    n_fast = int(round(duration_s * fast_hz))
    for k in range(n_fast):
        t = t0 + k / fast_hz
        for name, vals in (("EHYD1", {"PumpOutletPressure": 10000 + 2 * k, "LiftCylCapPressure": 50 + 0.02 * k,
                                      "ReturnPressure": 20.0}),
                           ("EHYD2", {"BoomCylPosition": 0.1 + 1e-5 * k, "PumpFlow": 40.0, "LiftSpoolCommand": 50})):
            if name == "EHYD1" and k in drop:
                continue
            msg = db.get_message_by_name(name)
            fid = msg.frame_id if priority is None else (msg.frame_id & 0x3FFFFFF) | (priority << 26)
            fid = (fid & ~0xFF) | sa
            ts = t + (rng.uniform(-jitter_s, jitter_s) if jitter_s else 0.0) + (2e-4 if name == "EHYD2" else 0)
            out.append(can.Message(timestamp=ts, arbitration_id=fid, is_extended_id=True,
                                   data=msg.encode(vals)))
        if k % (fast_hz // slow_hz) == 0:
            msg = db.get_message_by_name("EHYD3")
            out.append(can.Message(timestamp=t + 5e-4, arbitration_id=(msg.frame_id & ~0xFF) | sa,
                                   is_extended_id=True,
                                   data=msg.encode({"HydraulicOilTemp": 40.0 + 0.01 * k, "PumpShaftSpeed": 1500,
                                                    "PumpShaftTorque": 60.0})))
    for i, j in swap:  # reorder: two frames change places on the wire
        out[i], out[j] = out[j], out[i]
    return out


def decode_all(machine, msgs, chunks=None, **kw):
    got = {}
    dec = MachineDecoder(machine, on_rates=lambda name, r: got.setdefault("rates", {}).__setitem__(name, r), **kw)
    parts = [msgs] if chunks is None else np.array_split(np.array(msgs, dtype=object), chunks)
    cols = []
    for p in parts:
        if len(p):
            cols += dec.feed_arrays(*frame_arrays(list(p)))[0]
    cols += dec.finish()[0]
    by = {}
    for c in cols:
        by.setdefault(c.actuator, []).append(c)
    out = {a: (np.concatenate([c.seq for c in cs]), np.concatenate([c.t_s for c in cs]),
               np.concatenate([c.values for c in cs])) for a, cs in by.items()}
    return out, dec, got.get("rates", {})


def test_j1939_any_priority_source_address_names_actuator(machine):
    msgs = frames(machine, 3.0, sa=0x21, priority=3) + frames(machine, 3.0, sa=0x22, priority=7, t0=100.003)
    msgs.sort(key=lambda m: m.timestamp)
    # through a real python-can virtual bus
    with can.Bus(interface="virtual", channel="m13-j1939", preserve_timestamps=True) as tx, \
            can.Bus(interface="virtual", channel="m13-j1939") as rx:
        for m in msgs:
            tx.send(m)
        received = [rx.recv(1.0) for _ in msgs]
    assert all(r is not None for r in received)
    cols, dec, rates = decode_all(machine, received)
    assert set(cols) == {"excavator-7/boom", "sa22"}
    seq, t, v = cols["excavator-7/boom"]
    assert len(seq) == 300 and (np.diff(seq) == 1).all()
    # units: kPa -> Pa, bar -> Pa, m, degC with the J1939 offset; against cantools' own decode
    ref = machine.db.decode_message("EHYD1", received[0].data)
    assert v[0, COL["p_pump_pa"]] == pytest.approx(ref["PumpOutletPressure"] * 1e3)
    assert v[0, COL["p_cyl_pa"]] == pytest.approx(ref["LiftCylCapPressure"] * 1e5)
    assert v[0, COL["p_tank_pa"]] == pytest.approx(20.0 * 6894.757293168361, rel=1e-3)
    assert v[10, COL["x_m"]] == pytest.approx(0.1 + 1e-4, abs=1e-8)
    assert v[0, COL["t_oil_c"]] == pytest.approx(40.0, abs=0.006)
    assert v[0, COL["n_shaft_rad_per_s"]] == pytest.approx(1500 * math.pi / 30)
    assert v[0, COL["valve_cmd"]] == pytest.approx(0.5)
    assert pgn_of(0x0CFF1021) == pgn_of(0x1CFF1022) == 0xFF10
    assert pgn_of(0x18EA2100) == 0xEA00  # PDU1: the destination is not part of the PGN
    assert not dec.rejects


def test_rates_read_from_the_data(machine):
    for fast, slow in ((100, 10), (1000, 20), (50, 10), (10, 10)):
        cols, dec, rates = decode_all(machine, frames(machine, 4.0, fast_hz=fast, slow_hz=slow))
        r = rates["excavator-7/boom"]
        assert r.sample_period_s == pytest.approx(1 / fast) and r.clock_message == "EHYD1"
        assert r.channel_period_s[COL["t_oil_c"]] == pytest.approx(1 / slow)
        assert r.channel_period_s[COL["x_m"]] == pytest.approx(1 / fast)
        seq, t, v = cols["excavator-7/boom"]
        assert len(seq) == int(4.0 * fast)
        # the slow channels are held between their readings, never NaN while they arrive
        assert np.isfinite(v[:, COL["t_oil_c"]]).all()


def test_twin_config_follows_the_rates(machine):
    from hydrotwin.adapters.can.machine_decoder import attach
    from hydrotwin.twin.actuator import Twin

    from hydrotwin.twin.params import Params

    twin = Twin(Params())
    dec = MachineDecoder(machine, attach(twin, machine))
    dec.feed_arrays(*frame_arrays(frames(machine, 3.0)))
    cfg = twin.actuators["excavator-7/boom"].config
    # 100 Hz: a block grows from 20 ms towards min_block_samples (10) samples, but to no more
    # than the dp/dt window's quarter (0.2 s / min_window_blocks): 5 samples, 50 ms
    assert cfg.block.sample_period_s == 0.01 and cfg.block.block_samples == 5
    # stuck after as many readings as the 1 kHz contract: 30 fast, 6.5 slow
    assert cfg.block.stuck_s[COL["p_pump_pa"]] == pytest.approx(0.3)
    assert cfg.block.stuck_s[COL["t_oil_c"]] == pytest.approx(0.65)
    assert twin.config.block.sample_period_s == 1e-3  # the twin's own default is untouched


def test_block_length_is_the_configs_at_the_machines_rate(machine):
    """[blocks] block_samples x sample_period_s is the block's length at any rate, and a block
    grows to min_block_samples samples up to grow_max_s (100 ms) and the dp/dt window over
    min_window_blocks (50 ms): 40 ms at 1 kHz is 40 samples; 20 ms at 100 Hz grows to 5, at
    50 Hz to 2 (40 ms), at 10 Hz it is one; with min_block_samples = 1 it is 4 at 100 Hz for
    40 ms, and a period longer than the block is one sample. A longer dp/dt window lets the
    block grow to grow_max_s again."""
    from dataclasses import replace

    from hydrotwin.adapters.can.machine_decoder import Rates, twin_config_for
    from hydrotwin.twin.actuator import TwinConfig

    cfg = TwinConfig()
    cfg40 = replace(cfg, block=replace(cfg.block, block_samples=40))
    exact = replace(cfg, block=replace(cfg.block, min_block_samples=1))
    exact40 = replace(cfg40, block=replace(cfg40.block, min_block_samples=1))
    wide = replace(cfg, estimator=replace(cfg.estimator, dpdt_window_s=0.4))
    for P, base, n40, b1, b40, w in ((1e-3, 20, 40, 20, 40, 20), (2e-3, 10, 20, 10, 20, 10),
                                     (1e-2, 5, 5, 2, 4, 10), (2e-2, 2, 2, 1, 2, 5),
                                     (0.1, 1, 1, 1, 1, 1)):
        r = Rates(P, "EHYD1", {"EHYD1": P}, (P,) * len(SENSORS))
        assert twin_config_for(cfg, r, machine).block.block_samples == base
        assert twin_config_for(cfg40, r, machine).block.block_samples == n40
        assert twin_config_for(exact, r, machine).block.block_samples == b1
        assert twin_config_for(exact40, r, machine).block.block_samples == b40
        assert twin_config_for(wide, r, machine).block.block_samples == w


def test_no_counter_jitter_lost_frames_and_reordering(machine):
    clean, _, _ = decode_all(machine, frames(machine, 3.0))
    # jitter of +-2 ms on every frame (P/2 = 5 ms): the same sample numbers
    jit, dec, _ = decode_all(machine, frames(machine, 3.0, jitter_s=0.002, seed=3))
    assert (jit["excavator-7/boom"][0] == clean["excavator-7/boom"][0]).all()
    # lost clock frames leave gaps, counted
    lost, dec, _ = decode_all(machine, frames(machine, 3.0, drop=(50, 51, 200)))
    seq = lost["excavator-7/boom"][0]
    assert len(seq) == 297 and dec.rejects["lost_samples"] == 3
    assert 50 not in seq and 51 not in seq and 200 not in seq and 52 in seq
    # reordering on the wire (a frame 10 ms late) changes nothing
    msgs = frames(machine, 3.0)
    msgs2 = list(msgs)
    msgs2[100], msgs2[103] = msgs2[103], msgs2[100]
    re, dec, _ = decode_all(machine, msgs2, chunks=7)
    a, b = re["excavator-7/boom"], clean["excavator-7/boom"]
    assert (a[0] == b[0]).all() and np.array_equal(a[2], b[2], equal_nan=True)


def test_chunking_does_not_change_samples(machine):
    msgs = frames(machine, 5.0, jitter_s=0.001, seed=5)
    whole, _, _ = decode_all(machine, msgs)
    for k in (3, 17, 101):
        cut, _, _ = decode_all(machine, msgs, chunks=k)
        for i in range(3):
            assert np.array_equal(whole["excavator-7/boom"][i], cut["excavator-7/boom"][i], equal_nan=True)


def test_other_traffic_counted_by_id_never_an_error(machine):
    msgs = frames(machine, 3.0)
    rng = np.random.default_rng(1)
    extra = [can.Message(timestamp=100 + i * 0.01 + 3e-4, arbitration_id=0x0CF00400, is_extended_id=True,
                         data=rng.integers(0, 256, 8, dtype=np.uint8).tobytes()) for i in range(300)]
    extra += [can.Message(timestamp=100 + i * 0.1, arbitration_id=0x123, is_extended_id=False, data=b"\x01\x02") for i in range(30)]
    allm = sorted(msgs + extra, key=lambda m: m.timestamp)
    cols, dec, _ = decode_all(machine, allm)
    assert dec.other_ids == {"0x0CF00400": 300, "0x123": 30}
    assert dec.rejects["other traffic"] == 330 and set(dec.rejects) == {"other traffic"}
    assert len(cols["excavator-7/boom"][0]) == 300


MUX_FD_DBC = DBC_HEAD + '''BO_ 2365538593 MUXED: 8 ECU
 SG_ Page M : 0|8@1+ (1,0) [0|255] "" Vector__XXX
 SG_ PumpP m0 : 8|16@1+ (0.01,0) [0|600] "bar" Vector__XXX
 SG_ CapP m1 : 8|16@1+ (0.01,0) [0|600] "bar" Vector__XXX
 SG_ TempK m1 : 24|16@1+ (0.01,0) [0|600] "K" Vector__XXX
BO_ 2365538849 BIGFD: 64 ECU
 SG_ Pos : 400|16@1+ (0.01,0) [0|600] "mm" Vector__XXX
 SG_ FlowBE : 487|16@0- (0.01,0) [-300|300] "L/min" Vector__XXX
 SG_ Torque : 448|32@1- (0.001,0) [-1000|1000] "Nm" Vector__XXX
BA_DEF_ BO_ "VFrameFormat" ENUM "StandardCAN","ExtendedCAN","reserved","J1939PG","StandardCAN_FD","ExtendedCAN_FD";
BA_ "VFrameFormat" BO_ 2365538849 5;
'''


def mux_fd_machine(tmp_path):
    (tmp_path / "mf.dbc").write_text(MUX_FD_DBC)
    (tmp_path / "mf.toml").write_text('''[can]
dbc = "mf.dbc"
j1939 = true
[can.signals]
p_pump_bar = "MUXED.PumpP"
p_cyl_bar = "MUXED.CapP"
t_oil_c = "MUXED.TempK"
x_mm = "BIGFD.Pos"
q_pump_lpm = "BIGFD.FlowBE"
tq_nm = "BIGFD.Torque"
''')
    return load_machine(tmp_path / "mf.toml")


def test_multiplexed_signals_and_can_fd_64_bytes(tmp_path):
    m = mux_fd_machine(tmp_path)
    db = m.db
    mux, fd = db.get_message_by_name("MUXED"), db.get_message_by_name("BIGFD")
    assert fd.length == 64
    msgs = []
    for k in range(300):
        t = 10.0 + k * 0.01
        msgs.append(can.Message(timestamp=t, arbitration_id=mux.frame_id, is_extended_id=True,
                                data=mux.encode({"Page": k % 2, "PumpP" if k % 2 == 0 else "CapP": 100 + k * 0.01,
                                                 **({"TempK": 313.15} if k % 2 else {})})))
        msgs.append(can.Message(timestamp=t + 1e-4, arbitration_id=fd.frame_id, is_extended_id=True, is_fd=True,
                                data=fd.encode({"Pos": 100 + k * 0.01, "FlowBE": -12.34, "Torque": 55.5})))
    with can.Bus(interface="virtual", channel="m13-fd", preserve_timestamps=True, fd=True) as tx, \
            can.Bus(interface="virtual", channel="m13-fd", fd=True) as rx:
        for msg in msgs:
            tx.send(msg)
        received = [rx.recv(1.0) for _ in msgs]
    assert all(r is not None and (r.is_fd or len(r.data) <= 8) for r in received)
    dec = MachineDecoder(m)
    assert all(x.numpy_ok for x in dec.msgs)  # the numpy layout reproduces cantools'
    cols = dec.feed_arrays(*frame_arrays(received))[0] + dec.finish()[0]
    v = np.concatenate([c.values for c in cols])
    ref = db.decode_message("BIGFD", received[1].data)
    assert v[0, COL["x_m"]] == pytest.approx(ref["Pos"] * 1e-3)
    assert v[0, COL["q_pump_m3_per_s"]] == pytest.approx(-12.34 / 60000)
    assert v[0, COL["tq_shaft_nm"]] == pytest.approx(55.5)
    # each mux page updates its own channel; the other is held from the page before
    assert v[2, COL["p_pump_pa"]] == pytest.approx(db.decode_message("MUXED", received[4].data)["PumpP"] * 1e5)
    assert v[3, COL["p_cyl_pa"]] == pytest.approx(db.decode_message("MUXED", received[6].data)["CapP"] * 1e5)
    assert v[5, COL["t_oil_c"]] == pytest.approx(40.0)
    assert not dec.rejects


def test_numpy_layouts_equal_cantools_on_random_frames(tmp_path):
    """Big-endian, signed, unaligned and float fields: numpy and cantools give the same values."""
    dbc = DBC_HEAD + '''BO_ 2365540641 ODD: 8 ECU
 SG_ A : 3|13@1- (0.1,-5) [-1000|1000] "bar" Vector__XXX
 SG_ B : 23|12@0+ (0.5,0) [0|2000] "bar" Vector__XXX
 SG_ C : 35|21@0- (0.001,0) [-1000|1000] "mm" Vector__XXX
 SG_ D : 32|32@1- (1,0) [-1e9|1e9] "Nm" Vector__XXX
SIG_VALTYPE_ 2365540641 D : 1;
'''
    (tmp_path / "o.dbc").write_text(dbc)
    (tmp_path / "o.toml").write_text('[can]\ndbc = "o.dbc"\nj1939 = true\n[can.signals]\np_pump_bar = "ODD.A"\n'
                                     'p_cyl_bar = "ODD.B"\nx_mm = "ODD.C"\ntq_nm = "ODD.D"\n')
    m = load_machine(tmp_path / "o.toml")
    dec = MachineDecoder(m)
    (msg,) = dec.msgs
    assert msg.numpy_ok
    rng = np.random.default_rng(7)
    data = rng.integers(0, 256, (500, 64), dtype=np.uint8)
    for ch in msg.channels:
        mine = ch.field.physical(ch.field.raw(data))
        ref = np.array([m.db.decode_message("ODD", bytes(r[:8]), decode_choices=False)[ch.field.sig.name]
                        for r in data], dtype=float)
        assert np.allclose(mine, ref, equal_nan=True, rtol=1e-12, atol=0)


def test_twin_state_out_in_the_machine_layout(machine, tmp_path):
    msg = twin_state_frame(machine, "excavator-7/boom", 1.5e-12, 0.93, 0.88, 5)
    assert msg.arbitration_id & 0xFF == 0x2A and pgn_of(msg.arbitration_id) == 0xFF20
    d = machine.db.decode_message("TWINST", msg.data)
    assert d["VolEfficiency"] == pytest.approx(0.93) and d["MechEfficiency"] == pytest.approx(0.88)
    assert d["LeakCoeff40C"] == pytest.approx(1.5e-12) and d["TwinFlags"] == 5
    # no mapped message: our TWIN_STATE payload on PGN 0xFF48 from the configured address
    text = EXAMPLE.read_text().replace('twin_state = {', '# twin_state = {').replace('"0x2A"', '"0x33"')
    (tmp_path / "example-j1939.dbc").write_text((ROOT / "configs" / "example-j1939.dbc").read_text())
    (tmp_path / "e.toml").write_text(text)
    m2 = load_machine(tmp_path / "e.toml")
    msg2 = twin_state_frame(m2, "excavator-7/boom", 1.5e-12, 0.93, 0.88, 5)
    assert msg2.is_extended_id and msg2.arbitration_id == (6 << 26) | (0xFF48 << 8) | 0x33
    from hydrotwin.adapters.can.codec import decode_twin_state
    st = decode_twin_state(can.Message(arbitration_id=0x481, is_extended_id=False, data=msg2.data))
    assert st.eta_v == pytest.approx(0.93) and st.flags == 5


def test_missing_sensor_runs_absent(tmp_path, machine):
    """A machine without torque and speed gauges: those channels NaN, the twin marks them absent."""
    text = EXAMPLE.read_text().replace('tq_nm      = "EHYD3.PumpShaftTorque"', '').replace(
        'n_rpm      = "EHYD3.PumpShaftSpeed"', '')
    (tmp_path / "example-j1939.dbc").write_text((ROOT / "configs" / "example-j1939.dbc").read_text())
    (tmp_path / "e.toml").write_text(text)
    m = load_machine(tmp_path / "e.toml")
    assert m.absent == ("n_shaft", "tq_shaft")
    cols, _, _ = decode_all(m, frames(machine, 3.0))
    v = cols["excavator-7/boom"][2]
    assert np.isnan(v[:, COL["tq_shaft_nm"]]).all() and np.isfinite(v[:, COL["t_oil_c"]]).all()


COUNTER_DBC = DBC_HEAD + '''BO_ 2365526049 EHYD1: 8 ECU
 SG_ PumpP : 0|16@1+ (0.01,0) [0|600] "bar" Vector__XXX
 SG_ CapP : 16|16@1+ (0.01,0) [0|600] "bar" Vector__XXX
 SG_ Pos : 32|16@1+ (0.01,0) [0|600] "mm" Vector__XXX
 SG_ Ctr : 60|4@1+ (1,0) [0|15] "" Vector__XXX
'''


@pytest.mark.parametrize("with_counter", [True, False])
def test_optional_rolling_counter(tmp_path, with_counter):
    """A 4-bit counter (wraps every 16 frames): with it, timestamp jitter beyond half a period and
    outages longer than its wrap still give the right sample numbers (the time gap sizes the
    wraps); without it, such jitter is seen as repeats and gaps."""
    (tmp_path / "c.dbc").write_text(COUNTER_DBC)
    (tmp_path / "c.toml").write_text('[can]\ndbc = "c.dbc"\nj1939 = true\n'
                                     + ('counter = "EHYD1.Ctr"\n' if with_counter else "")
                                     + '[can.signals]\np_pump_bar = "EHYD1.PumpP"\np_cyl_bar = "EHYD1.CapP"\n'
                                     'x_mm = "EHYD2.Pos"\n'.replace("EHYD2", "EHYD1"))
    m = load_machine(tmp_path / "c.toml")
    msg = m.db.get_message_by_name("EHYD1")
    rng = np.random.default_rng(4)
    lost = set(range(500, 540)) | {100, 101, 102}   # 40 frames: more than two counter wraps
    msgs = []
    for k in range(1000):
        if k in lost:
            continue
        jit = rng.uniform(-0.008, 0.008) if 200 <= k < 300 else rng.uniform(-0.001, 0.001)
        msgs.append(can.Message(timestamp=50.0 + k * 0.01 + jit, arbitration_id=0x0CFF1021, is_extended_id=True,
                                data=msg.encode({"PumpP": 100 + 0.01 * k, "CapP": 50, "Pos": 10, "Ctr": k % 16})))
    cols, dec, rates = decode_all(m, msgs, chunks=9)
    seq, t, v = cols["sa21"]
    if with_counter:
        assert (seq == np.array([k for k in range(1000) if k not in lost])).all()
        assert dec.rejects["lost_samples"] == len(lost) and not dec.rejects["slot_repeat"]
        assert v[:, COL["p_pump_pa"]] == pytest.approx((100 + 0.01 * seq) * 1e5)
    else:
        assert dec.rejects["slot_repeat"] + dec.rejects["lost_samples"] > len(lost)


def test_bad_counter_is_one_line(tmp_path):
    from hydrotwin.adapters.errors import UserError

    (tmp_path / "c.dbc").write_text(COUNTER_DBC)
    (tmp_path / "c.toml").write_text('[can]\ndbc = "c.dbc"\nj1939 = true\ncounter = "EHYD1.PumpP"\n'
                                     '[can.signals]\np_pump_bar = "EHYD1.PumpP"\np_cyl_bar = "EHYD1.CapP"\n'
                                     'x_mm = "EHYD1.Pos"\n')
    with pytest.raises(UserError, match=r"c\.toml: can\.counter: EHYD1\.PumpP is not a plain unsigned"):
        load_machine(tmp_path / "c.toml")


def test_non_j1939_machine_ids_match_exactly(tmp_path):
    """Without j1939 the ids match exactly (11-bit and 29-bit alike) and the machine is node1;
    the same PGN from another priority or source address is other traffic."""
    (tmp_path / "s.dbc").write_text(DBC_HEAD + '''BO_ 291 PRESS: 8 ECU
 SG_ Pump : 0|16@1+ (0.01,0) [0|600] "bar" Vector__XXX
 SG_ Cap : 16|16@1+ (0.01,0) [0|600] "bar" Vector__XXX
BO_ 2365526049 MOTION: 8 ECU
 SG_ Pos : 0|16@1+ (0.01,0) [0|600] "mm" Vector__XXX
''')
    (tmp_path / "s.toml").write_text('[can]\ndbc = "s.dbc"\n[can.signals]\np_pump_bar = "PRESS.Pump"\n'
                                     'p_cyl_bar = "PRESS.Cap"\nx_mm = "MOTION.Pos"\n[can.actuators]\n"1" = "rig/arm"\n')
    m = load_machine(tmp_path / "s.toml")
    p, mo = m.db.get_message_by_name("PRESS"), m.db.get_message_by_name("MOTION")
    msgs = []
    for k in range(300):
        t = k * 0.01
        msgs.append(can.Message(timestamp=t, arbitration_id=0x123, is_extended_id=False,
                                data=p.encode({"Pump": 100, "Cap": 50})))
        msgs.append(can.Message(timestamp=t + 1e-4, arbitration_id=0x0CFF1021, is_extended_id=True,
                                data=mo.encode({"Pos": 10 + 0.01 * k})))
        msgs.append(can.Message(timestamp=t + 2e-4, arbitration_id=0x18FF1022, is_extended_id=True,
                                data=mo.encode({"Pos": 99})))
    cols, dec, rates = decode_all(m, msgs)
    assert set(cols) == {"rig/arm"} and len(cols["rig/arm"][0]) == 300
    assert dec.other_ids == {"0x18FF1022": 300}
    assert cols["rig/arm"][2][5, COL["x_m"]] == pytest.approx((10 + 0.05) * 1e-3)


def test_node_option_selects_source_addresses(machine):
    msgs = sorted(frames(machine, 3.0, sa=0x21) + frames(machine, 3.0, sa=0x22, t0=100.003),
                  key=lambda m: m.timestamp)
    dec = MachineDecoder(machine, nodes=[0x22])
    cols = dec.feed_arrays(*frame_arrays(msgs))[0] + dec.finish()[0]
    assert {c.actuator for c in cols} == {"sa22"}
    assert dec.rejects["other_node"] == len(msgs) // 2
