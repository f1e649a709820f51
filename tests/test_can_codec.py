"""CAN codec and assembler: checked against cantools' own decoder and against each other."""

from __future__ import annotations

import math
import random

import can
import cantools
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hydrotwin.adapters.can.assembler import REASONS, SampleAssembler
from hydrotwin.adapters.can.frame_batch import decode_frame_batch, flags_of
from hydrotwin.adapters.can.codec import (TwinState, decode_physical, decode_twin_state, encode, encode_drive,
                                encode_twin_state)
from hydrotwin.adapters.can.layout import DBC_PATH, LAYOUT, MESSAGES, PRESSURE
from hydrotwin.twin.sample import SENSOR_BITS, SENSORS, Sample
from hydrotwin.twin.units import M3S_PER_LPM, RAD_S_PER_RPM

DB = cantools.database.load_file(str(DBC_PATH))
NODES = st.integers(1, 127)

# physical ranges in SI, from the contract table (independent of the code under test)
RANGES = {
    "p_pump_pa": (0, 655.35e5, 0.01e5), "p_cyl_pa": (0, 655.35e5, 0.01e5), "p_tank_pa": (0, 655.35e5, 0.01e5),
    "x_m": (0, 0.65535, 1e-5), "q_pump_m3_per_s": (0, 655.35 * M3S_PER_LPM, 0.01 * M3S_PER_LPM),
    "valve_cmd": (-1.0, 1.0, 0.01), "t_oil_c": (-40.0, 150.0, 0.01),
    "n_shaft_rad_per_s": (0, 10000 * RAD_S_PER_RPM, 0.25 * RAD_S_PER_RPM), "tq_shaft_nm": (-327.68, 327.67, 0.01),
}


@st.composite
def samples(draw):
    vals = {n: draw(st.floats(lo, hi, allow_nan=False)) for n, (lo, hi, _) in RANGES.items()}
    return Sample(t_s=draw(st.floats(0, 1e6)), seq=draw(st.integers(0, 10_000)), **vals)


@given(samples(), NODES)
@settings(max_examples=300, deadline=None)
def test_round_trip_within_resolution(s, node):
    msgs = encode(s, node) + [encode_drive(s, node, seq=s.seq)]
    assert [m.arbitration_id for m in msgs] == [0x180 + node, 0x280 + node, 0x380 + node]
    asm = SampleAssembler(node)
    out = list(asm.feed_all([msgs[2], msgs[0], msgs[1]]))  # drive first so the sample holds it
    assert len(out) == 1
    got = out[0]
    assert got.fault == 0 and got.seq == s.seq % 256 and got.actuator == f"node{node}"
    for n, (_, _, res) in RANGES.items():
        assert abs(getattr(got, n) - getattr(s, n)) <= res / 2 * (1 + 1e-9), n
    assert sum(asm.rejects.values()) == 0


@given(st.sampled_from(MESSAGES), st.binary(min_size=8, max_size=8))
@settings(max_examples=500, deadline=None)
def test_decoder_matches_cantools(name, data):
    lay = LAYOUT[name]
    ref = DB.decode_message(lay.frame_id(1), data, decode_choices=False, scaling=True)
    ours = decode_physical(lay, data)
    assert ours.keys() == ref.keys()
    for k in ref:
        assert ours[k] == pytest.approx(ref[k], rel=1e-12, abs=1e-18), k


@given(st.binary(min_size=8, max_size=8), NODES)
@settings(max_examples=300, deadline=None)
def test_assembler_values_match_cantools(pdata, node):
    """Any pressure frame: each sensor is cantools' value in SI or NaN with its fault bit exactly
    when cantools' value lies outside the DBC range or the status bit is set."""
    ref = DB.decode_message(0x181, pdata, decode_choices=False)
    msg = can.Message(arbitration_id=0x180 + node, data=pdata, is_extended_id=False, timestamp=1.0)
    asm = SampleAssembler(node)
    (s,) = list(asm.feed_all([msg]))
    sig = {x.name: x for x in DB.get_message_by_name("HYD_PRESSURE").signals}
    for i, (dbc, field) in enumerate((("p_pump", "p_pump_pa"), ("p_cyl", "p_cyl_pa"), ("p_tank", "p_tank_pa"))):
        bad = bool(ref["status"] & (1 << i)) or not (sig[dbc].minimum <= ref[dbc] <= sig[dbc].maximum)
        assert math.isnan(getattr(s, field)) == bad
        assert bool(s.fault & SENSOR_BITS[field]) == bad
        if not bad:
            assert getattr(s, field) == pytest.approx(ref[dbc] * 1e5)


def test_twin_state_round_trip_and_cantools():
    st_ = TwinState(3.2e-12, 0.9312, 0.8871, flags=0b101001, seq=77)
    m = encode_twin_state(st_, node=5)
    assert m.arbitration_id == 0x485
    ref = DB.decode_message(0x481, m.data)
    assert ref["leak_coeff"] == pytest.approx(3.2e-12) and ref["flags"] == 0b101001 and ref["seq"] == 77
    back = decode_twin_state(m)
    assert back.leak_coeff_m3_per_s_pa == pytest.approx(3.2e-12, abs=1e-14)
    assert back.eta_v == pytest.approx(0.9312, abs=1e-4) and back.eta_m == pytest.approx(0.8871, abs=1e-4)
    assert (back.flags, back.seq) == (0b101001, 77)
    assert decode_twin_state(can.Message(arbitration_id=0x181, data=bytes(8), is_extended_id=False)) is None



def test_twin_state_efficiency_without_estimate_reads_back_as_nan():
    # a non-finite value is sent as the raw maximum: for the efficiencies that is outside the
    # DBC range [0, 1], so a receiver reads NaN
    m = encode_twin_state(TwinState(1e-12, math.nan, math.inf, flags=1, seq=3), node=2)
    raw = LAYOUT["TWIN_STATE"].fmt.unpack_from(m.data)
    assert raw[1:3] == (0xFFFF, 0xFFFF)
    back = decode_twin_state(m)
    assert math.isnan(back.eta_v) and math.isnan(back.eta_m)
    assert (back.flags, back.seq) == (1, 3)


def test_flag_bits_documented_in_the_dbc_are_the_envelopes():
    from hydrotwin.twin.envelope import FLAG_BITS

    sig = DB.get_message_by_name("TWIN_STATE").get_signal_by_name("flags")
    assert sig.maximum == sum(FLAG_BITS.values())  # every bit the twin sets, and no other
    words = {"leakage": "leakage", "efficiency": "efficiency departure", "over_temperature": "over-temperature",
             "over_pressure": "over-pressure", "sensor_fault": "sensor fault", "stale": "stale input"}
    want = ", ".join(f"bit {b.bit_length() - 1} {words[k]}" for k, b in FLAG_BITS.items())
    assert sig.comment == f"Alarms: {want}."


def _sample(i: int) -> Sample:
    return Sample(t_s=i * 1e-3, seq=i, p_pump_pa=120e5, p_cyl_pa=80e5, p_tank_pa=2e5, x_m=0.2,
                  q_pump_m3_per_s=5e-4, valve_cmd=0.5, t_oil_c=50.0, n_shaft_rad_per_s=150.0, tq_shaft_nm=40.0)


def _msg(i, data, **kw):
    return can.Message(arbitration_id=i, data=data, is_extended_id=kw.pop("is_extended_id", False), **kw)


def _run(msgs, node=1):
    asm = SampleAssembler(node)
    return list(asm.feed_all(msgs)), asm.rejects


def test_every_bad_frame_reason():
    good = encode(_sample(0), 1)
    cases = {
        "unknown_id": [_msg(0x123, bytes(8), timestamp=0)],
        "other_node": [_msg(0x182, bytes(8), timestamp=0)],
        "twin_state": [encode_twin_state(TwinState(0, 1, 1), 1)],
        "wrong_length": [_msg(0x181, bytes(7), timestamp=0)],
        "extended_id": [_msg(0x181, bytes(8), is_extended_id=True, timestamp=0)],
        "remote_frame": [_msg(0x181, None, is_remote_frame=True, dlc=8, timestamp=0)],
        "error_frame": [can.Message(is_error_frame=True, timestamp=0)],
        "fd_frame": [_msg(0x181, bytes(8), is_fd=True, timestamp=0)],
    }
    for reason, msgs in cases.items():
        out, rej = _run(msgs)
        assert out == [] and rej == {reason: 1}, (reason, rej)
    # time backwards: clamped, kept
    a, b = encode(_sample(1), 1)
    a.timestamp, b.timestamp = 1.0, 0.5
    out, rej = _run([a, b])
    assert rej["time_backwards"] == 1 and len(out) == 1 and out[0].t_s == 1.0
    # repeat and skip
    frames = good + encode(_sample(0), 1) + encode(_sample(4), 1)
    out, rej = _run(frames)
    assert rej["seq_repeat"] == 2 and rej["seq_skip"] == 6 and len(out) == 2
    # fault bit -> NaN + fault bit
    s = _sample(2)
    s.fault = SENSOR_BITS["p_cyl_pa"] | SENSOR_BITS["x_m"]
    out, rej = _run(encode(s, 1))
    assert math.isnan(out[0].p_cyl_pa) and math.isnan(out[0].x_m) and not math.isnan(out[0].p_pump_pa)
    assert out[0].fault == SENSOR_BITS["p_cyl_pa"] | SENSOR_BITS["x_m"] and rej["fault_bit"] == 2
    # out of range: valve 101 %, oil 200 C
    s = _sample(3)
    s.valve_cmd = 1.01
    s.t_oil_c = 200.0
    msgs = [encode_drive(s, 1, 0)] + encode(s, 1)
    out, rej = _run(msgs)
    assert math.isnan(out[0].valve_cmd) and math.isnan(out[0].t_oil_c)
    assert out[0].fault == SENSOR_BITS["valve_cmd"] | SENSOR_BITS["t_oil_c"] and rej["out_of_range"] == 2
    # reserved status bit
    m = _msg(0x181, bytes([0] * 7 + [0x80]), timestamp=0)
    out, rej = _run([m])
    assert rej["status_reserved"] == 1 and rej["half_sample"] == 1
    # lost motion frame -> pressure-only half sample
    p0, m0 = encode(_sample(0), 1)
    p1, _ = encode(_sample(1), 1)
    p2, m2 = encode(_sample(2), 1)
    out, rej = _run([p0, m0, p1, p2, m2])
    assert len(out) == 3 and math.isnan(out[1].x_m) and not math.isnan(out[1].p_pump_pa) and out[1].fault == 0
    assert rej["half_sample"] == 1 and rej["seq_skip"] == 1
    assert set(rej) <= set(REASONS)


def _random_stream(rng: random.Random, n: int) -> list[can.Message]:
    msgs, t, seq_d = [], 0.0, 0
    for i in range(n):
        s = _sample(i)
        for f in SENSORS:
            if rng.random() < 0.02:
                s.fault |= SENSOR_BITS[f]
        if rng.random() < 0.02:
            s.valve_cmd = 1.2
        frames = encode(s, 1)
        if i % 10 == 0:
            frames.insert(0, encode_drive(s, 1, seq_d))
            seq_d += 1
        r = rng.random()
        if r < 0.03:
            frames.pop(rng.randrange(len(frames)))
        elif r < 0.05:
            frames.append(frames[0])
        elif r < 0.07:
            frames.reverse()
        elif r < 0.09:
            frames.append(_msg(rng.choice([0x100, 0x182, 0x481, 0x181]), bytes(rng.randrange(9)), timestamp=t))
        elif r < 0.10:
            frames.append(can.Message(is_error_frame=True, timestamp=t))
        for f in frames:
            t += 0.0005 if rng.random() > 0.01 else -0.003
            f.timestamp = t
        msgs += frames
    return msgs


@pytest.mark.parametrize("seed", range(5))
def test_frame_batch_decoder_equals_streaming(seed):
    msgs = _random_stream(random.Random(seed), 3000)
    out, rej = _run(msgs)
    blk = decode_frame_batch(*flags_of(msgs)[:4], node=1, flags=flags_of(msgs)[4])
    assert blk.rejects == +rej
    got = blk.to_samples()
    assert len(got) == len(out)
    for a, b in zip(got, out):
        assert a.t_s == b.t_s and a.seq == b.seq and a.fault == b.fault and a.actuator == b.actuator
        np.testing.assert_allclose(a.values(), b.values(), rtol=1e-12, equal_nan=True)


def test_the_kept_parse_of_the_dbc_is_cantools_own():
    """``hydrotwin.dbc.json`` holds what cantools parses from the DBC's present bytes (after an
    edit of the DBC: python -m hydrotwin.adapters.can.layout), and the tables built from it are
    the tables built from cantools' parse."""
    import json

    from hydrotwin.adapters.can import layout

    kept = json.loads(layout.PARSE_PATH.read_text(encoding="utf-8"))
    assert kept == {"dbc": "hydrotwin.dbc", "dbc_sha256": layout.dbc_sha256(),
                    "messages": layout.cantools_parse()}, "run: python -m hydrotwin.adapters.can.layout"
    fresh = layout.layouts(layout.cantools_parse())
    for name in MESSAGES:
        a, b = LAYOUT[name], fresh[name]
        assert (a.name, a.base_id, a.length, a.signals, a.fmt.format, a.index) == \
               (b.name, b.base_id, b.length, b.signals, b.fmt.format, b.index)


def test_a_kept_parse_of_other_bytes_or_a_damaged_one_is_not_used(tmp_path):
    """An edited DBC is parsed by cantools, not taken from a parse kept for its old bytes; a kept
    file that is not JSON, or lacks the hash, is passed over the same way."""
    import json

    from hydrotwin.adapters.can import layout

    dbc = tmp_path / "hydrotwin.dbc"
    text = DBC_PATH.read_text()
    p_pump = ' SG_ p_pump : 0|16@1+ (0.01,0) [0|655.35] "bar" TWIN'
    assert p_pump in text
    dbc.write_text(text.replace(p_pump, ' SG_ p_pump : 0|16@1+ (0.02,0) [0|1310.7] "bar" TWIN'))
    kept = tmp_path / "hydrotwin.dbc.json"
    kept.write_text(layout.PARSE_PATH.read_text())  # the shipped DBC's parse, beside an edited DBC
    for content in (None, "{not json", '{"messages": {}}'):
        if content is not None:
            kept.write_text(content)
        tables = layout.layouts(layout.parse(dbc, kept))
        assert tables[PRESSURE].sig("p_pump").scale == 0.02 and tables[PRESSURE].sig("p_pump").maximum == 1310.7
    layout.write_parse(dbc, kept)  # kept again for the edited bytes
    assert layout.parse(dbc, kept) == layout.cantools_parse(dbc)
    # and it is what is used for them (not cantools again): a kept scale of 0.03 comes back
    doc = json.loads(kept.read_text())
    doc["messages"][PRESSURE]["signals"][0].update(scale=0.03)
    kept.write_text(json.dumps(doc))
    assert layout.layouts(layout.parse(dbc, kept))[PRESSURE].sig("p_pump").scale == 0.03
    # the same DBC checked out with CRLF line ends has the kept parse's hash
    crlf = tmp_path / "crlf.dbc"
    crlf.write_bytes(DBC_PATH.read_bytes().replace(b"\n", b"\r\n"))
    assert layout.dbc_sha256(crlf) == layout.dbc_sha256() != layout.dbc_sha256(dbc)

