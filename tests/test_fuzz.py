"""Fuzzing the frame path and the Zenoh JSON path with hypothesis: no exception escapes, every
reject is counted by reason, estimates stay finite.

Frames: valid bench frames of two nodes interleaved with junk (any 11/29-bit id, lengths 0..8 and
CAN FD 12..64, error and remote frames), seq jumps, duplicates, time going backwards, flipped
bytes. The accounting invariant is stated in ``frame_fuzz`` (frames = dropped by one reason +
kept drive frames + 2 * samples - half_sample). The streaming ``CanDecoder`` and the vectorised
``can_array_columns`` must give the same samples and rejects; the samples then go through
``hydrotwin.twin.actuator.Twin``.
"""

from __future__ import annotations

import json
import math
import random
from collections import Counter

import can
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import frame_fuzz as ff
from hydrotwin.adapters.can.assembler import REASONS, SampleAssembler
from hydrotwin.adapters.can.frame_batch import decode_frame_batch
from hydrotwin.adapters.runtime.decode import (CanArrayDecoder, CanDecoder, can_array_columns, columns_from_samples,
                             concat_by_actuator)
from hydrotwin.adapters.zenoh.telemetry import REJECT_REASONS, TelemetryDecoder
from hydrotwin.twin.params import Params
from hydrotwin.twin.sample import SENSORS
from hydrotwin.twin.actuator import Twin

POOL = {1: ff.bench_frames(1.5, node=1, seed=1), 5: ff.bench_frames(1.5, node=5, seed=2)}
FUZZ = settings(max_examples=40, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

OP = st.one_of(
    st.tuples(st.just("bench"), st.sampled_from([1, 5]), st.integers(0, 4000), st.integers(1, 400)),
    st.tuples(st.just("junk"), st.integers(1, 40)),
    st.tuples(st.just("dup"), st.integers(1, 5)),
    st.tuples(st.just("back"), st.floats(0.0, 5.0)),
    st.tuples(st.just("flip"), st.integers(0, 7)),
    st.tuples(st.just("short"), st.integers(0, 7)),
)


def _copy(m: can.Message, t: float) -> can.Message:
    return can.Message(timestamp=t, arbitration_id=m.arbitration_id, is_extended_id=m.is_extended_id,
                       is_remote_frame=m.is_remote_frame, is_error_frame=m.is_error_frame,
                       is_fd=m.is_fd, dlc=m.dlc, data=bytes(m.data))


def build(ops, seed: int) -> list[can.Message]:
    """The frames an op list describes (deterministic for a seed)."""
    rng = random.Random(seed)
    out: list[can.Message] = []
    shift = 0.0
    t = 0.0
    for op in ops:
        kind = op[0]
        if kind == "bench":
            pool = POOL[op[1]]
            a = op[2] % len(pool)
            for m in pool[a:a + op[3]]:
                t = m.timestamp + shift
                out.append(_copy(m, t))
        elif kind == "junk":
            for _ in range(op[1]):
                out.append(ff.junk_frame(rng, t + rng.uniform(-0.01, 0.01)))
        elif kind == "dup" and out:
            last = out[-1]
            out += [_copy(last, last.timestamp) for _ in range(op[1])]
        elif kind == "back":
            shift -= op[1]
        elif kind == "flip" and out and out[-1].data and not out[-1].is_remote_frame:
            d = bytearray(out[-1].data)
            d[op[1] % len(d)] ^= rng.randrange(1, 256)
            out[-1] = can.Message(timestamp=out[-1].timestamp, arbitration_id=out[-1].arbitration_id,
                                  is_extended_id=out[-1].is_extended_id, is_fd=out[-1].is_fd,
                                  data=bytes(d))
        elif kind == "short" and out and not out[-1].is_remote_frame:
            m = out[-1]
            out[-1] = can.Message(timestamp=m.timestamp, arbitration_id=m.arbitration_id,
                                  is_extended_id=m.is_extended_id, data=bytes(m.data)[:op[1]])
    return out


def stream(msgs) -> tuple[list, CanDecoder]:
    dec = CanDecoder()
    samples = []
    for m in msgs:
        samples += dec.feed(m)
    samples += dec.flush()
    return samples, dec


def check_twin(samples) -> Twin:
    twin = Twin(Params())
    ff.twin_feed(twin, samples)
    fed = Counter(s.actuator for s in samples)
    for name, a in twin.actuators.items():
        # every sample the twin did not take is counted (a repeat, or an unconfirmed jump)
        assert a.samples + a.rejects["seq_repeat"] + a.rejects["seq_jump"] == fed[name]
        if a.last_estimate is not None:
            assert ff.nonfinite_state(a.last_estimate) == [], name
    json.dumps(twin.summary(), allow_nan=False)  # the summary is strict JSON (no NaN)
    return twin


@FUZZ
@given(st.lists(OP, min_size=1, max_size=25), st.integers(0, 2**32 - 1))
def test_can_decoder_fuzz(ops, seed):
    msgs = build(ops, seed)
    samples, dec = stream(msgs)
    rejects = dec.rejects
    assert set(rejects) <= set(REASONS)
    assert dec.frames == len(msgs)
    ref, kept_drive = ff.reference_checks(msgs)
    for r in ff.DROP_REASONS:
        assert rejects.get(r, 0) == ref.get(r, 0), r
    ff.check_accounting(len(msgs), rejects, len(samples), kept_drive)
    by: dict[str, list[float]] = {}
    for s in samples:
        by.setdefault(s.actuator, []).append(s.t_s)
        assert 0 <= s.seq <= 255
    for ts in by.values():
        assert all(b >= a for a, b in zip(ts, ts[1:])), "sample times go back"
    check_twin(samples)


@FUZZ
@given(st.lists(OP, min_size=1, max_size=25), st.integers(0, 2**32 - 1))
def test_block_path_equals_stream_path(ops, seed):
    msgs = build(ops, seed)
    samples, dec = stream(msgs)
    ids, data, dlc, ts, flags = ff.as_arrays(msgs)
    cols, rejects = can_array_columns(ids, data, dlc, ts, flags)
    assert rejects == +dec.rejects
    want = {}
    for s in samples:
        want.setdefault(s.actuator, []).append(s)
    got = {c.actuator: c for c in cols}
    assert set(got) == set(want)
    for name, lst in want.items():
        w = columns_from_samples(name, lst, "seq")
        g = got[name]
        assert np.array_equal(w.seq, g.seq)
        assert np.array_equal(w.t_s, g.t_s)
        assert np.array_equal(w.values, g.values, equal_nan=True)
        assert np.array_equal(w.faulty, g.faulty)


@FUZZ
@given(st.lists(OP, min_size=1, max_size=25), st.integers(0, 2**32 - 1),
       st.lists(st.floats(0.0, 1.0), max_size=8), st.sampled_from([None, [1], [5], [1, 5]]))
def test_cut_anywhere_equals_one_block(ops, seed, cuts, nodes):
    """Replay decodes a long recording block by block: however the frames are cut (empty
    blocks, a cut between a HYD_PRESSURE and its HYD_MOTION, after a drive frame, inside a
    repeat or a time step back), the samples and rejects are those of one whole block."""
    msgs = build(ops, seed)
    arrays = ff.as_arrays(msgs)
    whole, want_rej = can_array_columns(*arrays, nodes)
    at = [0] + sorted(int(c * len(msgs)) for c in cuts) + [len(msgs)]
    dec = CanArrayDecoder(nodes)
    parts, rejects = [], Counter()
    for a, b in zip(at, at[1:]):
        cols, rej = dec.feed(*(x[a:b] for x in arrays))
        parts += cols
        rejects.update(rej)
    cols, rej = dec.finish()
    parts += cols
    rejects.update(rej)
    assert +rejects == +want_rej
    got = {c.actuator: c for c in concat_by_actuator(parts)}
    assert set(got) == {c.actuator for c in whole}
    for w in whole:
        g = got[w.actuator]
        assert np.array_equal(w.seq, g.seq) and np.array_equal(w.t_s, g.t_s)
        assert np.array_equal(w.values, g.values, equal_nan=True)
        assert np.array_equal(w.faulty, g.faulty)


@pytest.mark.parametrize("block", [1, 2, 3, 7])
def test_cut_at_every_frame_carries_the_state(block):
    """Cuts everywhere: a repeated and a skipped seq, time stepping back, a faulty drive
    reading and a pressure frame whose motion frame is lost each cross some cut."""
    msgs = POOL[1][:900]
    ids, data, dlc, ts, flags = ff.as_arrays(msgs)
    p_rows = np.flatnonzero(ids == 0x181)
    m_rows = np.flatnonzero(ids == 0x281)
    order = [i for i in range(len(ids)) if i != m_rows[40]]  # a lone pressure frame, a skip
    at = order.index(p_rows[20])
    order.insert(at + 1, p_rows[20])                          # a repeated seq
    ids, data, dlc, ts, flags = (a[order].copy() for a in (ids, data, dlc, ts, flags))
    data[np.flatnonzero(ids == 0x381)[3], 7] |= 1             # the oil thermometer flags a fault
    ts[500:510] -= 0.02                                        # the clock steps back
    whole, want_rej = can_array_columns(ids, data, dlc, ts, flags)
    for reason in ("seq_repeat", "seq_skip", "time_backwards", "fault_bit", "half_sample"):
        assert want_rej[reason] > 0, reason
    dec = CanArrayDecoder()
    parts, rejects = [], Counter()
    for a in range(0, len(ids), block):
        cols, rej = dec.feed(ids[a:a + block], data[a:a + block], dlc[a:a + block],
                             ts[a:a + block], flags[a:a + block])
        parts += cols
        rejects.update(rej)
    cols, rej = dec.finish()
    rejects.update(rej)
    (got,) = concat_by_actuator(parts + cols)
    (w,) = whole
    assert +rejects == +want_rej
    assert np.array_equal(w.seq, got.seq) and np.array_equal(w.t_s, got.t_s)
    assert np.array_equal(w.values, got.values, equal_nan=True)
    assert np.array_equal(w.faulty, got.faulty)


@FUZZ
@given(st.lists(OP, min_size=1, max_size=15), st.integers(0, 2**32 - 1),
       st.sampled_from([[1], [5], [7], [1, 5]]))
def test_node_filter_counts_other_nodes_only(ops, seed, nodes):
    """With --node: frames of other nodes are other_node, nothing is counted for them twice."""
    msgs = build(ops, seed)
    dec = CanDecoder(nodes)
    samples = []
    for m in msgs:
        samples += dec.feed(m)
    samples += dec.flush()
    assert {s.actuator for s in samples} <= {f"node{n}" for n in nodes}
    ids, data, dlc, ts, flags = ff.as_arrays(msgs)
    cols, rejects = can_array_columns(ids, data, dlc, ts, flags, nodes)
    assert rejects == +dec.rejects
    assert sum(len(c) for c in cols) == len(samples)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.lists(st.tuples(st.integers(0, 0x7FF), st.binary(min_size=0, max_size=8),
                          st.floats(-1e6, 1e6), st.booleans()), max_size=60))
def test_assembler_raw_frames(frames):
    """Arbitrary 11-bit frames (ids near the contract) into one node's assembler and block."""
    msgs = [can.Message(timestamp=t, arbitration_id=(0x180 + (i & 0x7F)) if near else i,
                        is_extended_id=False, data=d) for i, d, t, near in frames]
    a = SampleAssembler(1)
    out = list(a.feed_all(msgs))
    assert a.frames == len(msgs) and a.samples == len(out)
    ids, data, dlc, ts, flags = ff.as_arrays(msgs)
    blk = decode_frame_batch(ids, data, dlc, ts, 1, flags)
    assert blk.rejects == +a.rejects
    assert ff.same_samples(blk.to_samples(), out)


@pytest.mark.parametrize("bad_t", [math.nan, math.inf, -math.inf])
def test_nonfinite_frame_time_does_not_poison_the_twin(bad_t):
    """A frame with a NaN/inf receive time (a damaged recording): counted, never spreads."""
    msgs = [_copy(m, m.timestamp) for m in POOL[1][:900]]
    msgs[300] = _copy(msgs[300], bad_t)
    samples, dec = stream(msgs)
    assert all(math.isfinite(s.t_s) for s in samples)
    assert dec.rejects["bad_time"] == 1
    ids, data, dlc, ts, flags = ff.as_arrays(msgs)
    cols, rejects = can_array_columns(ids, data, dlc, ts, flags)
    assert rejects == +dec.rejects
    assert all(np.isfinite(c.t_s).all() for c in cols)
    check_twin(samples)


# ------------------------------------------------------------------ Zenoh JSON

KEY = "hydraulics/m1/boom/telemetry"
_json_leaf = st.one_of(st.none(), st.booleans(), st.integers(-2**70, 2**70),
                       st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=8))
_json = st.recursive(_json_leaf, lambda c: st.one_of(st.lists(c, max_size=4),
                                                     st.dictionaries(st.text(max_size=6), c, max_size=5)),
                     max_leaves=20)
_FIELDS = ["seq", "t", "fault", "p_pump_bar", "p_cyl_bar", "p_tank_bar", "x_mm", "q_pump_lpm",
           "valve_pct", "t_oil_c", "n_rpm", "tq_nm", "extra"]
_sample_like = st.dictionaries(st.sampled_from(_FIELDS), _json_leaf, max_size=12)


def _check_decoder(dec: TelemetryDecoder, payloads) -> None:
    n = 0
    for p in payloads:
        before = sum(dec.rejected.values())
        out = dec.decode(KEY, p)
        n += len(out)
        for s in out:
            assert s.actuator == "m1/boom"
            assert math.isfinite(s.t_s) and 0 <= s.seq < 2**64
            for name in SENSORS:
                v = getattr(s, name)
                assert math.isnan(v) or math.isfinite(v)
        if not out:
            assert sum(dec.rejected.values()) > before  # nothing taken: a reason was counted
    assert set(dec.rejected) <= set(REJECT_REASONS)
    assert dec.accepted == n


@settings(max_examples=150, deadline=None, derandomize=True)
@given(st.lists(st.one_of(
    st.binary(max_size=200),
    _json.map(lambda v: json.dumps(v).encode()),
    _sample_like.map(lambda v: json.dumps(v).encode()),
    st.lists(_sample_like, max_size=5).map(lambda v: json.dumps(v).encode()),
    _sample_like.map(lambda v: json.dumps(v).encode()[:-1]),
), min_size=1, max_size=10))
def test_telemetry_decoder_fuzz(payloads):
    _check_decoder(TelemetryDecoder(), payloads)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.lists(st.fixed_dictionaries({"seq": st.integers(0, 300), "t": st.floats(0, 100)},
                                      optional={f: st.one_of(st.none(), st.floats(-2e4, 2e4))
                                                for f in _FIELDS[3:12]}), min_size=1, max_size=300))
def test_telemetry_samples_through_the_twin(objs):
    """Plausible but random samples (any seq order, repeats, dropouts) through the twin."""
    dec = TelemetryDecoder()
    samples = []
    for i in range(0, len(objs), 20):
        samples += dec.decode(KEY, json.dumps(objs[i:i + 20]).encode())
    check_twin(samples)


def _one(payload) -> tuple[list, Counter, Counter]:
    dec = TelemetryDecoder()
    out = dec.decode(KEY, payload)
    return out, dec.rejected, dec.flagged


GOOD = {"seq": 1, "t": 0.5, "p_pump_bar": 150.0, "x_mm": 10.0}


@pytest.mark.parametrize("payload, reason", [
    (b"", "invalid_json"),
    (b"{", "invalid_json"),
    (b"{'seq': 1}", "invalid_json"),
    (b'{"seq": 1, "t": NaN}', "nan_or_infinity"),
    (b'{"seq": 1, "t": Infinity}', "nan_or_infinity"),
    (b'{"seq": 1, "t": -Infinity}', "nan_or_infinity"),
    (b'{"seq": 1, "t": 1e999}', "huge_number"),
    (b'{"seq": 123456789012345678901234567890, "t": 0}', "huge_number"),
    (b'{"seq": 1, "t": 0, "x_mm": ' + b"9" * 5000 + b"}", "huge_number"),
    (b"[" * 100_000 + b"]" * 100_000, "too_deep"),
    (b'{"seq": 1, "seq": 2, "t": 0}', "duplicate_key"),
    (b"[]", "empty_batch"),
    (b"17", "not_object"),
    (b'"text"', "not_object"),
    (b"null", "not_object"),
    (b'{"t": 0}', "missing_seq"),
    (b'{"seq": 1}', "missing_t"),
    (b'{"seq": "1", "t": 0}', "wrong_type"),
    (b'{"seq": 1.0, "t": 0}', "wrong_type"),
    (b'{"seq": true, "t": 0}', "wrong_type"),
    (b'{"seq": 1, "t": "0"}', "wrong_type"),
    (b'{"seq": 1, "t": 0, "p_pump_bar": "150"}', "wrong_type"),
    (b'{"seq": 1, "t": 0, "p_pump_bar": [1]}', "wrong_type"),
    (b'{"seq": 1, "t": 0, "p_pump_bar": {"v": 1}}', "wrong_type"),
    (b'{"seq": -1, "t": 0}', "bad_seq"),
    (b'{"seq": 18446744073709551616, "t": 0}', "bad_seq"),
    (b'{"seq": 1, "t": 1e13}', "bad_t"),
    (b'{"seq": 1, "t": 0, "fault": 4096}', "bad_fault"),
    (b'{"seq": 1, "t": 0, "fault": 1.5}', "wrong_type"),
    (b"\xff\xfe{}", "not_utf8"),
    (b'{"seq": 1, "t": 0, "x": "\xc3\x28"}', "not_utf8"),
    ("[" + "0," * 20_001 + "0]", "batch_too_long"),
])
def test_telemetry_bad_payloads(payload, reason):
    out, rejected, _ = _one(payload)
    assert out == [] and rejected == Counter({reason: 1 if reason != "batch_too_long" else 1})


def test_telemetry_10_mb_message_rejected_unparsed():
    big = b'{"seq": 1, "t": 0, "pad": "' + b"x" * (10 * 1024 * 1024) + b'"}'
    out, rejected, _ = _one(big)
    assert out == [] and rejected == Counter({"too_large": 1})


def test_telemetry_unknown_keys_and_out_of_range_are_flagged_not_dropped():
    obj = dict(GOOD, colour="red", nested={"a": [1, 2, {"b": None}]}, p_cyl_bar=1e6)
    out, rejected, flagged = _one(json.dumps(obj).encode())
    assert len(out) == 1 and not rejected
    assert flagged == Counter({"unknown_key": 2, "out_of_range": 1})
    assert math.isnan(out[0].p_cyl_pa) and out[0].p_pump_pa == 150e5


def test_telemetry_deeply_nested_unknown_value_is_bounded():
    deep = "[" * 50_000 + "]" * 50_000
    out, rejected, _ = _one(('{"seq": 1, "t": 0, "junk": ' + deep + "}").encode())
    assert out == [] and rejected == Counter({"too_deep": 1})


def test_telemetry_one_bad_object_in_a_batch_keeps_the_others():
    batch = [GOOD, {"seq": "x", "t": 0}, dict(GOOD, seq=2), 5]
    out, rejected, _ = _one(json.dumps(batch).encode())
    assert [s.seq for s in out] == [1, 2]
    assert rejected == Counter({"wrong_type": 1, "not_object": 1})


def test_telemetry_bad_key():
    dec = TelemetryDecoder()
    for key in ("hydraulics/m1/telemetry", "other/m1/boom/telemetry", "hydraulics/*/boom/telemetry",
                "hydraulics//boom/telemetry", ""):
        assert dec.decode(key, json.dumps(GOOD).encode()) == []
    assert dec.rejected == Counter({"bad_key": 5})


_LOG_LINE = st.tuples(st.integers(0, 10**6 - 1), st.sampled_from([0x181, 0x281, 0x7FF, 0x000]),
                      st.binary(min_size=8, max_size=8), st.sampled_from("RT"))


@FUZZ
@given(st.lists(_LOG_LINE, min_size=1, max_size=120),
       st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 46),
                          st.sampled_from(b"0123456789afAFgG()#. -_RTrx\t\x00\xff")), max_size=12),
       st.sampled_from([60, 500, 1 << 20]), st.booleans())
def test_log_arrays_equal_the_reader_on_damaged_lines_of_one_length(tmp_path_factory, lines, hits, chunk, gz):
    """candump lines of one length (the `.log` fast path parses such a chunk as its bytes
    reshaped), any byte of any of them replaced: the frame arrays and the damage equal the
    line-by-line reader's, whatever the chunks' cut."""
    import gzip

    from hydrotwin.adapters.can.frame_batch import flags_of
    from hydrotwin.adapters.can.recordings import iter_log_arrays, open_reader

    text = [bytearray(f"(1800000000.{us:06d}) can0 {cid:03X}#{data.hex().upper()} {rt}".encode())
            for us, cid, data, rt in lines]
    for row, col, byte in hits:
        text[row % len(text)][col] = byte
    path = tmp_path_factory.mktemp("log") / ("f.log.gz" if gz else "f.log")
    body = b"\n".join(bytes(t) for t in text) + b"\n"
    path.write_bytes(gzip.compress(body) if gz else body)
    damage: list = []
    parts = list(iter_log_arrays(path, damage, chunk_bytes=chunk))
    got = [np.concatenate([q[i] for q in parts]) if parts else None for i in range(5)]
    reader = open_reader(path)
    want = flags_of(list(reader))
    assert damage == reader.damage
    if parts:
        assert all(np.array_equal(a, b) and a.dtype == b.dtype for a, b in zip(got, want))
    else:
        assert len(want[0]) == 0
