"""J1939 transport protocol (SAE J1939-21): multi-packet groups sent by BAM and by RTS/CTS,
reassembled by a passive listener and decoded by cantools; aborts, incomplete and out-of-order
transfers counted by reason. Frames are built here byte by byte as J1939-21 lays them out and
go over real python-can virtual buses into the machine decoder."""

from __future__ import annotations

import os
from pathlib import Path

import can
import numpy as np
import pytest

from hydrotwin.adapters.can.j1939_tp import TpReassembler
from hydrotwin.adapters.can.machine import load_machine
from hydrotwin.adapters.can.machine_decoder import MachineDecoder, frame_arrays, pgn_of
from hydrotwin.twin.sample import SENSORS

COL = {n: i for i, n in enumerate(SENSORS)}
SA, PEER = 0x21, 0x30
EXT = 0x80000000  # the DBC's flag of a 29-bit id

DBC = f'''VERSION ""
NS_ :
BS_:
BU_: HYDECU TWIN

BO_ {EXT | 0x0CFF1021} EHYD1: 8 HYDECU
 SG_ PumpOutletPressure : 0|16@1+ (2,0) [0|128500] "kPa" TWIN
 SG_ LiftCylCapPressure : 16|16@1+ (0.02,0) [0|1285] "bar" TWIN

BO_ {EXT | 0x0CFF1121} EHYD2: 8 HYDECU
 SG_ BoomCylPosition : 0|16@1+ (1e-05,0) [0|0.64255] "m" TWIN

BO_ {EXT | 0x18FF3021} EHYDL: 20 HYDECU
 SG_ Status : 0|8@1+ (1,0) [0|250] "" TWIN
 SG_ HydraulicOilTemp : 96|16@1+ (0.01,-273) [-40|210] "degC" TWIN
 SG_ PumpShaftSpeed : 128|16@1+ (0.125,0) [0|8031.875] "rpm" TWIN
 SG_ PumpShaftTorque : 144|16@1+ (0.01,-320) [-320|322.55] "Nm" TWIN

BO_ {EXT | 0x18EF3021} PROPA: 40 HYDECU
 SG_ HydraulicOilTemp : 200|16@1+ (0.01,-273) [-40|210] "degC" TWIN
 SG_ PumpShaftSpeed : 264|16@1+ (0.125,0) [0|8031.875] "rpm" TWIN
 SG_ PumpShaftTorque : 304|16@1+ (0.01,-320) [-320|322.55] "Nm" TWIN
'''


def _config(tmp_path: Path, slow: str) -> Path:
    (tmp_path / "tp.dbc").write_text(DBC)
    cfg = tmp_path / f"tp-{slow}.toml"
    cfg.write_text(f'''[can]
dbc = "tp.dbc"
j1939 = true
[can.signals]
p_pump_bar = "EHYD1.PumpOutletPressure"
p_cyl_bar = "EHYD1.LiftCylCapPressure"
x_mm = "EHYD2.BoomCylPosition"
t_oil_c = "{slow}.HydraulicOilTemp"
n_rpm = "{slow}.PumpShaftSpeed"
tq_nm = "{slow}.PumpShaftTorque"
[can.actuators]
"0x21" = "excavator-7/boom"
''')
    return cfg


# --------------------------------------------------------------------------- J1939-21 frames

def _cm_id(sa: int, da: int, prio: int = 7) -> int:
    return (prio << 26) | (0xEC << 16) | (da << 8) | sa


def _dt_id(sa: int, da: int, prio: int = 7) -> int:
    return (prio << 26) | (0xEB << 16) | (da << 8) | sa


def _pgn3(pgn: int) -> list[int]:
    return [pgn & 0xFF, (pgn >> 8) & 0xFF, pgn >> 16]


def _msg(t: float, fid: int, data) -> can.Message:
    return can.Message(timestamp=t, arbitration_id=fid, is_extended_id=True, data=bytes(data))


def dt_frames(sa, da, payload: bytes, t0: float, gap: float, seqs=None) -> list[can.Message]:
    """TP.DT: sequence number 1..n, 7 data bytes each, the last one padded with 0xFF."""
    n = -(-len(payload) // 7)
    out = []
    for i, seq in enumerate(seqs or range(1, n + 1)):
        chunk = payload[7 * (seq - 1): 7 * seq]
        out.append(_msg(t0 + i * gap, _dt_id(sa, da), [seq, *chunk, *[0xFF] * (7 - len(chunk))]))
    return out


def bam(sa, pgn, payload: bytes, t0: float, gap: float = 0.05, seqs=None) -> list[can.Message]:
    n = -(-len(payload) // 7)
    cm = _msg(t0, _cm_id(sa, 0xFF), [0x20, len(payload) & 0xFF, len(payload) >> 8, n, 0xFF, *_pgn3(pgn)])
    return [cm] + dt_frames(sa, 0xFF, payload, t0 + gap, gap, seqs)


def rts(sa, da, pgn, payload, t, per_cts=0xFF):
    n = -(-len(payload) // 7)
    return _msg(t, _cm_id(sa, da), [0x10, len(payload) & 0xFF, len(payload) >> 8, n, per_cts, *_pgn3(pgn)])


def cts(responder, originator, pgn, count, nxt, t):
    return _msg(t, _cm_id(responder, originator), [0x11, count, nxt, 0xFF, 0xFF, *_pgn3(pgn)])


def eoma(responder, originator, pgn, payload, t):
    n = -(-len(payload) // 7)
    return _msg(t, _cm_id(responder, originator),
                [0x13, len(payload) & 0xFF, len(payload) >> 8, n, 0xFF, *_pgn3(pgn)])


def abort(sender, to, pgn, reason, t):
    return _msg(t, _cm_id(sender, to), [0xFF, reason, 0xFF, 0xFF, 0xFF, *_pgn3(pgn)])


def cmdt(sa, da, pgn, payload, t0, per_cts=2, gap=0.01) -> list[can.Message]:
    """RTS, then CTS windows of ``per_cts`` packets (the second window asks for one packet of
    the first again, as a receiver that missed it would), the packets, EoMA."""
    n = -(-len(payload) // 7)
    out, t = [rts(sa, da, pgn, payload, t0, per_cts)], t0
    nxt, retried = 1, False
    while nxt <= n:
        t += gap
        start = nxt - 1 if nxt > 1 and not retried else nxt  # one retransmission request
        retried = retried or start < nxt
        count = min(per_cts, n - start + 1)
        out.append(cts(da, sa, pgn, count, start, t))
        seqs = list(range(start, start + count))
        out += dt_frames(sa, da, payload, t + gap, gap, seqs)
        t += gap * (count + 1)
        nxt = start + count
    out.append(eoma(da, sa, pgn, payload, t + gap))
    return out


def feed_all(tp: TpReassembler, msgs):
    return [r for m in msgs if (r := tp.feed(m.timestamp, m.arbitration_id, m.data)) is not None]


# --------------------------------------------------------------------------- reassembler

@pytest.fixture(scope="module")
def db():
    import cantools

    return cantools.database.load_string(DBC, strict=False)


def test_bam_reassembled_and_decoded_by_cantools(db):
    m = db.get_message_by_name("EHYDL")
    payload = m.encode({"Status": 3, "HydraulicOilTemp": 47.25, "PumpShaftSpeed": 1500, "PumpShaftTorque": 61.5})
    assert len(payload) == 20
    frames = bam(SA, 0xFF30, payload, 10.0)
    assert len(frames) == 1 + 3 and frames[-1].data[-1] == 0xFF  # 20 bytes: 3 packets, padded
    tp = TpReassembler()
    (got,) = feed_all(tp, frames)
    assert got.data == payload and got.mode == "bam" and got.t_s == pytest.approx(10.15)
    assert pgn_of(got.frame_id) == 0xFF30 and got.frame_id & 0xFF == SA and got.frame_id >> 26 == 7
    assert pgn_of(db.get_message_by_name("EHYDL").frame_id) == pgn_of(got.frame_id)
    d = db.decode_message("EHYDL", got.data)
    assert d["HydraulicOilTemp"] == pytest.approx(47.25) and d["PumpShaftSpeed"] == 1500
    assert tp.completed == {"bam": 1} and not tp.failures and not tp.sessions


def test_rts_cts_with_a_retransmission_request_reassembled(db):
    m = db.get_message_by_name("PROPA")
    payload = m.encode({"HydraulicOilTemp": 52.5, "PumpShaftSpeed": 1750.125, "PumpShaftTorque": -12.25})
    assert len(payload) == 40  # 6 packets
    frames = cmdt(SA, PEER, 0xEF00, payload, 5.0, per_cts=2)
    seqs = [f.data[0] for f in frames if pgn_of(f.arbitration_id) == 0xEB00]
    assert seqs == [1, 2, 2, 3, 4, 5, 6]  # the second CTS asked for packet 2 again
    tp = TpReassembler()
    (got,) = feed_all(tp, frames)
    assert got.data == payload and got.mode == "cmdt" and got.destination == PEER
    # PDU1: the id carries the destination, as the frame would as a single one
    assert got.frame_id & 0x3FFFF00 == 0x0EF3000 and pgn_of(got.frame_id) == 0xEF00
    d = db.decode_message("PROPA", got.data)
    assert d["PumpShaftSpeed"] == pytest.approx(1750.125) and d["PumpShaftTorque"] == pytest.approx(-12.25)
    assert tp.completed == {"cmdt": 1} and not tp.failures and not tp.sessions  # EoMA closed it


def test_two_senders_interleaved_each_reassembled(db):
    m = db.get_message_by_name("EHYDL")
    p1 = m.encode({"Status": 1, "HydraulicOilTemp": 40.0, "PumpShaftSpeed": 1000, "PumpShaftTorque": 10.0})
    p2 = m.encode({"Status": 2, "HydraulicOilTemp": 60.0, "PumpShaftSpeed": 2000, "PumpShaftTorque": 20.0})
    frames = sorted(bam(0x21, 0xFF30, p1, 1.0) + bam(0x22, 0xFF30, p2, 1.01), key=lambda f: f.timestamp)
    got = feed_all(TpReassembler(), frames)
    assert {(g.source, g.data) for g in got} == {(0x21, p1), (0x22, p2)}


@pytest.mark.parametrize("case, failures", [
    # a BAM packet skipped or repeated: the transfer is dropped, its later packets are strays
    ("gap", {"out of order": 1, "packet outside a transfer": 1}),
    ("repeat", {"out of order": 1, "packet outside a transfer": 3}),
    ("timeout", {"incomplete (timeout)": 1, "packet outside a transfer": 3}),
    ("superseded", {"incomplete (superseded)": 1}),
    ("abort", {"aborted (3: timeout)": 1}),
    ("abort_unknown", {"aborted (250: reason not identified)": 1}),
    ("eoma_early", {"incomplete (EoMA before all data seen)": 1}),
    ("stray", {"packet outside a transfer": 1}),
    ("bad_count", {"bad announcement": 1}),
    ("end", {"incomplete (end of data)": 1}),
])
def test_failed_transfers_counted_by_reason(case, failures):
    payload = bytes(range(30))  # 5 packets
    tp = TpReassembler()
    if case == "gap":
        frames = bam(SA, 0xFF30, payload, 0.0, seqs=[1, 2, 4, 5])
    elif case == "repeat":
        frames = bam(SA, 0xFF30, payload, 0.0, seqs=[1, 2, 2, 3, 4, 5])
    elif case == "timeout":  # T1: 750 ms between two BAM packets at most
        frames = bam(SA, 0xFF30, payload, 0.0, seqs=[1, 2])
        frames += [f for f in bam(SA, 0xFF30, payload, 2.0, seqs=[3, 4, 5])[1:]]
    elif case == "superseded":
        frames = bam(SA, 0xFF30, payload, 0.0, seqs=[1, 2]) + bam(SA, 0xFF30, payload, 0.2)
    elif case == "abort":
        frames = cmdt(SA, PEER, 0xEF00, payload, 0.0)[:4] + [abort(PEER, SA, 0xEF00, 3, 0.1)]
    elif case == "abort_unknown":
        frames = cmdt(SA, PEER, 0xEF00, payload, 0.0)[:4] + [abort(SA, PEER, 0xEF00, 250, 0.1)]
    elif case == "eoma_early":
        frames = cmdt(SA, PEER, 0xEF00, payload, 0.0)[:4] + [eoma(PEER, SA, 0xEF00, payload, 0.1)]
    elif case == "stray":
        frames = dt_frames(SA, 0xFF, payload, 0.0, 0.05)[:1]
    elif case == "bad_count":  # 30 bytes need 5 packets, the announcement says 4
        frames = [_msg(0.0, _cm_id(SA, 0xFF), [0x20, 30, 0, 4, 0xFF, *_pgn3(0xFF30)])]
    else:
        frames = bam(SA, 0xFF30, payload, 0.0, seqs=[1, 2, 3])
    got = feed_all(tp, frames)
    tp.finish()
    done = 1 if case == "superseded" else 0  # the second BAM completes
    assert len(got) == done and tp.completed.total() == done
    assert tp.failures == failures and not tp.sessions


def test_cmdt_packet_outside_the_cts_window_is_ignored_and_counted():
    payload = bytes(range(28))  # 4 packets
    frames = [rts(SA, PEER, 0xEF00, payload, 0.0), cts(PEER, SA, 0xEF00, 2, 1, 0.01)]
    frames += dt_frames(SA, PEER, payload, 0.02, 0.01, seqs=[1, 3])   # 3 is not in the window
    frames += dt_frames(SA, PEER, payload, 0.04, 0.01, seqs=[2])
    frames += [cts(PEER, SA, 0xEF00, 2, 3, 0.06)] + dt_frames(SA, PEER, payload, 0.07, 0.01, seqs=[3, 4])
    tp = TpReassembler()
    (got,) = feed_all(tp, frames)
    assert got.data == payload and tp.failures == {"out of order": 1}


# --------------------------------------------------------------------------- through the decoder

def _machine_traffic(db, slow: str, seconds: float = 4.0):
    """100 Hz EHYD1/EHYD2 single frames from SA 0x21, the slow channels every 0.5 s as a
    multi-packet group (BAM for EHYDL, RTS/CTS to PEER for PROPA), a DM1 by BAM beside them."""
    m1, m2, ms = (db.get_message_by_name(n) for n in ("EHYD1", "EHYD2", slow))
    out, want = [], []
    for k in range(int(seconds * 100)):
        t = 100.0 + k / 100
        out.append(_msg(t, m1.frame_id, m1.encode({"PumpOutletPressure": 10000 + 2 * k, "LiftCylCapPressure": 50})))
        out.append(_msg(t + 2e-4, m2.frame_id, m2.encode({"BoomCylPosition": 0.1})))
        if k % 50 == 0:
            temp = 40.0 + k / 100
            vals = {"HydraulicOilTemp": temp, "PumpShaftSpeed": 1500 + k, "PumpShaftTorque": 60.0}
            if slow == "EHYDL":
                vals["Status"] = 1
            payload = ms.encode(vals)
            tp = (bam(SA, 0xFF30, payload, t + 1e-3, gap=0.05) if slow == "EHYDL"
                  else cmdt(SA, PEER, 0xEF00, payload, t + 1e-3, per_cts=3, gap=0.005))
            out += tp
            want.append((tp[-1].timestamp if slow == "EHYDL" else
                         max(f.timestamp for f in tp if pgn_of(f.arbitration_id) == 0xEB00), temp, 1500 + k))
        if k % 100 == 7:  # DM1 (PGN 0xFECA) from the engine, 10 bytes by BAM: not mapped
            out += bam(0x00, 0xFECA, bytes(range(10)), t, gap=0.05)
    out.sort(key=lambda m: m.timestamp)
    return out, want


@pytest.mark.parametrize("slow", ["EHYDL", "PROPA"])
def test_multi_packet_channels_through_a_virtual_bus_into_the_decoder(tmp_path, db, slow):
    machine = load_machine(_config(tmp_path, slow))
    msgs, want = _machine_traffic(db, slow)
    chan = f"m13-tp-{slow}-{os.getpid()}"
    with can.Bus(interface="virtual", channel=chan, preserve_timestamps=True) as tx, \
            can.Bus(interface="virtual", channel=chan) as rx:
        for m in msgs:
            tx.send(m)
        received = [rx.recv(1.0) for _ in msgs]
    assert all(r is not None for r in received)
    dec = MachineDecoder(machine)
    samples = []
    for m in received:  # the live entry point, frame by frame
        samples += dec.feed(m)
    samples += dec.flush()
    assert len(samples) == 400
    t = np.array([s.t_s for s in samples])
    temp = np.array([s.t_oil_c for s in samples])
    speed = np.array([s.n_shaft_rad_per_s for s in samples]) * 30 / np.pi
    # each sample holds the latest complete transfer (held up to 1.5 of its 0.5 s period)
    for i, (t_done, temp_w, rpm_w) in enumerate(want):
        t_next = want[i + 1][0] if i + 1 < len(want) else np.inf
        sel = (t + 0.005 >= t_done) & (t + 0.005 < t_next)
        assert sel.any()
        assert temp[sel] == pytest.approx(temp_w, abs=0.006) and speed[sel] == pytest.approx(rpm_w)
    assert np.isnan(temp[t + 0.005 < want[0][0]]).all()  # nothing before the first transfer
    n_dm1 = 4
    assert dec.tp.completed == ({"bam": len(want) + n_dm1} if slow == "EHYDL"
                                else {"cmdt": len(want), "bam": n_dm1})
    # the DM1 is reassembled too and counted as other traffic by its own id; no TP frame is
    assert dec.other_ids == {"0x1CFECA00": 4}
    assert set(dec.rejects) == {"other traffic"}


def test_decoder_counts_failed_transfers_and_keeps_going(tmp_path, db):
    machine = load_machine(_config(tmp_path, "EHYDL"))
    msgs, want = _machine_traffic(db, "EHYDL", seconds=3.0)
    # lose the second packet of the second transfer, abort nothing: one out-of-order BAM
    dts = [i for i, m in enumerate(msgs) if pgn_of(m.arbitration_id) == 0xEB00 and m.arbitration_id & 0xFF == SA]
    del msgs[dts[4]]
    dec = MachineDecoder(machine)
    cols = []
    arrays = frame_arrays(msgs)
    for part in np.array_split(np.arange(len(msgs)), 7):  # in chunks, as a recording is read
        cols += dec.feed_arrays(*(a[part] for a in arrays))[0]
    cols += dec.finish()[0]
    assert dec.tp.completed["bam"] == len(want) - 1 + 3  # and 3 DM1
    assert dec.rejects["j1939 tp out of order"] == 1
    assert sum(len(c) for c in cols) == 300
