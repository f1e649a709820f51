"""``record --config`` and ``play --config``: a machine's frames (29-bit, multi-packet groups by
J1939 BAM) recorded from and played onto real python-can virtual buses as they are, the map
checked before anything opens, what came of each mapped message and at what rate said at the
end, ``--only-machine`` keeping just the machine's frames; real files, read back by python-can."""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

import can
import cantools
import numpy as np
import pytest
from test_machine_tp import DBC, SA, _config, _msg, bam

from hydrotwin.adapters.can.machine import load_machine
from hydrotwin.adapters.can.machine_decoder import MachineDecoder, frame_arrays
from hydrotwin.adapters.cli.main import main

ENGINE = 0x0CF00400      # EEC1 from the engine (SA 0): other traffic
DB = cantools.database.load_string(DBC, strict=False)


def machine_traffic(seconds: float = 2.0, t0: float = 1000.0) -> list[can.Message]:
    """EHYD1/EHYD2 at 100 Hz from SA 0x21 (EHYD1 at priority 3 and 6 in turn: matched by PGN),
    EHYDL every 0.5 s by BAM, engine EEC1 at 100 Hz, a DM1 by BAM (unmapped), an 11-bit frame."""
    m1, m2, ml = (DB.get_message_by_name(n) for n in ("EHYD1", "EHYD2", "EHYDL"))
    out = []
    for k in range(int(seconds * 100)):
        t = t0 + k / 100
        fid1 = m1.frame_id if k % 2 else (m1.frame_id & 0x3FFFFFF) | (6 << 26)  # priority 3 or 6
        out.append(_msg(t, fid1, m1.encode({"PumpOutletPressure": 10000 + 2 * k, "LiftCylCapPressure": 50})))
        out.append(_msg(t + 2e-4, m2.frame_id, m2.encode({"BoomCylPosition": 0.1 + 1e-4 * k})))
        out.append(_msg(t + 4e-4, ENGINE, bytes([k & 0xFF] * 8)))
        if k % 50 == 0:
            out += bam(SA, 0xFF30, ml.encode({"Status": 1, "HydraulicOilTemp": 40 + k / 100,
                                               "PumpShaftSpeed": 1500, "PumpShaftTorque": 60.0}),
                       t + 1e-3, gap=0.05)
        if k == 30:
            out += bam(0x00, 0xFECA, bytes(range(10)), t + 3e-3, gap=0.05)
            out.append(can.Message(timestamp=t + 6e-3, arbitration_id=0x123, is_extended_id=False,
                                   data=b"\x01\x02"))
    out.sort(key=lambda m: m.timestamp)
    return out


def _key(m: can.Message):
    return (m.arbitration_id, m.is_extended_id, bytes(m.data), round(m.timestamp, 6))


def _is_machine(m: can.Message) -> bool:
    """Independently of the tally: mapped PGNs from 0x21 and the BAM frames of EHYDL."""
    pgn = (m.arbitration_id >> 8) & 0x3FFFF
    if not m.is_extended_id:
        return False
    if pgn & 0x3FF00 in (0xEC00, 0xEB00):
        return m.arbitration_id & 0xFF == SA
    return pgn in (0xFF10, 0xFF11, 0xFF30)


def _decode(machine, msgs):
    dec = MachineDecoder(machine)
    cols = dec.feed_arrays(*frame_arrays(msgs))[0] + dec.finish()[0]
    return np.concatenate([c.values for c in cols]), dec


def _record(tmp_path, cfg, name, *extra) -> tuple[int, list[can.Message], list[can.Message]]:
    """``hydrotwin record --config`` on a virtual bus (in a thread: the virtual interface is
    per process) while the machine's traffic is sent with its own timestamps."""
    chan = f"m13-rec-{name}-{os.getpid()}"
    out = tmp_path / f"{name}.log"
    rc = {}
    th = threading.Thread(target=lambda: rc.setdefault("rc", main(
        ["record", "--from", f"can:virtual:{chan}", "--out", str(out), "--config", str(cfg),
         "--duration", "3", *extra])))
    th.start()
    deadline = time.monotonic() + 10
    while not out.exists() and time.monotonic() < deadline:  # the writer opens after the bus
        time.sleep(0.01)
    sent = machine_traffic()
    with can.Bus(interface="virtual", channel=chan, preserve_timestamps=True) as tx:
        for m in sent:
            tx.send(m)
    th.join(30)
    return rc["rc"], sent, list(can.LogReader(str(out))) if out.exists() else []


def test_record_config_records_every_frame_as_it_is_and_says_what_came(tmp_path, capsys):
    cfg = _config(tmp_path, "EHYDL")
    rc, sent, got = _record(tmp_path, cfg, "all")
    err = capsys.readouterr().err
    assert rc == 0, err
    assert [_key(m) for m in got] == [_key(m) for m in sent]  # 29-bit ids, 11-bit, TP: as sent
    assert f"recorded {len(sent)} records" in err
    assert "record: machine: EHYD1 from excavator-7/boom: 200 frames, 100 Hz" in err
    assert "record: machine: EHYD2 from excavator-7/boom: 200 frames, 100 Hz" in err
    # four BAM transfers 0.5 s apart: one message each, below the rates the twin is checked at
    assert "EHYDL from excavator-7/boom: 4 multi-packet messages, 2 Hz (outside the 10 Hz..1 kHz" in err
    n_other = sum(not _is_machine(m) for m in sent)
    assert f"other traffic: {n_other} frames (4 ids)" in err  # EEC1, DM1's TP.CM and TP.DT, 0x123


def test_record_only_machine_keeps_what_the_twin_reads(tmp_path, capsys):
    cfg = _config(tmp_path, "EHYDL")
    rc, sent, got = _record(tmp_path, cfg, "only", "--only-machine")
    err = capsys.readouterr().err
    assert rc == 0, err
    assert [_key(m) for m in got] == [_key(m) for m in sent if _is_machine(m)]
    assert f"{sum(not _is_machine(m) for m in sent)} frames of other traffic not written" in err
    # the twin reads the same samples from it as from the whole bus
    machine = load_machine(cfg)
    full, dec_full = _decode(machine, sent)
    mine, dec_mine = _decode(machine, got)
    assert full.shape == (200, full.shape[1]) and np.array_equal(full, mine, equal_nan=True)
    assert dec_full.rejects["other traffic"] > 0 and not dec_mine.rejects


def _write_log(path: Path, msgs) -> None:
    with can.Logger(str(path)) as w:
        for m in msgs:
            w.on_message_received(m)


def _play(tmp_path, rec, cfg, *extra, name="p"):
    chan = f"m13-play-{name}-{os.getpid()}"
    with can.Bus(interface="virtual", channel=chan) as rx:
        rc = main(["play", str(rec), "--to", f"can:virtual:{chan}", "--speed", "4", "--config", str(cfg), *extra])
        got = []
        while (m := rx.recv(0.2)) is not None:
            got.append(m)
    return rc, got


def test_play_config_plays_the_frames_as_recorded_and_reports_rates(tmp_path, capsys):
    cfg = _config(tmp_path, "EHYDL")
    rec = tmp_path / "machine.log"
    sent = machine_traffic(1.0)
    _write_log(rec, sent)
    rc, got = _play(tmp_path, rec, cfg, name="all")
    err = capsys.readouterr().err
    assert rc == 0, err
    strip = lambda m: (m.arbitration_id, m.is_extended_id, bytes(m.data))  # noqa: E731
    assert [strip(m) for m in got] == [strip(m) for m in sent]
    assert "play: machine: EHYD1 from excavator-7/boom: 100 frames, 100 Hz (400 Hz on the bus at --speed 4)" in err
    assert "EHYDL from excavator-7/boom: 2 multi-packet messages" in err
    assert "warning" not in err
    # --only-machine: the machine's frames only, the twin reads the same samples from them
    rc, mine = _play(tmp_path, rec, cfg, "--only-machine", name="only")
    err = capsys.readouterr().err
    assert rc == 0, err
    assert [strip(m) for m in mine] == [strip(m) for m in sent if _is_machine(m)]
    assert f"({sum(not _is_machine(m) for m in sent)} frames of other traffic not sent)" in err
    machine = load_machine(cfg)
    for m, s in zip(mine, (m for m in sent if _is_machine(m))):
        m.timestamp = s.timestamp  # the bus stamps receive times; compare the recorded timing
    assert np.array_equal(_decode(machine, sent)[0], _decode(machine, mine)[0], equal_nan=True)


def test_play_config_warns_before_playing_a_recording_without_the_machine(tmp_path, capsys):
    cfg = _config(tmp_path, "EHYDL")
    rec = tmp_path / "engine.log"
    _write_log(rec, [m for m in machine_traffic(1.0) if not _is_machine(m)])
    rc, got = _play(tmp_path, rec, cfg, name="none")
    err = capsys.readouterr().err
    assert rc == 0 and got
    warn = err.index("play: warning: none of the machine's messages (EHYD1, EHYD2, EHYDL)")
    assert warn < err.index("played ")  # said before anything is sent
    assert "not seen: EHYD1, EHYD2, EHYDL (none of the machine's messages" in err


@pytest.mark.parametrize("cmd", ["record", "play"])
def test_a_bad_map_is_one_line_and_nothing_opens(tmp_path, capsys, cmd):
    cfg = _config(tmp_path, "EHYDL")
    cfg.write_text(cfg.read_text().replace("EHYD2.BoomCylPosition", "EHYD2.NoSuchSignal"))
    rec = tmp_path / "m.log"
    _write_log(rec, machine_traffic(0.2))
    chan = f"m13-bad-{cmd}-{os.getpid()}"
    out = tmp_path / "out.log"
    argv = (["record", "--from", f"can:virtual:{chan}", "--out", str(out), "--duration", "0.2"]
            if cmd == "record" else ["play", str(rec), "--to", f"can:virtual:{chan}", "--fast"])
    with can.Bus(interface="virtual", channel=chan) as rx:
        rc = main(argv + ["--config", str(cfg)])
        assert rx.recv(0.1) is None
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1
    assert f"{cfg}: can.signals.x_mm: message EHYD2 has no signal 'NoSuchSignal'" in err
    assert not out.exists()


def test_only_machine_needs_a_map_and_a_map_needs_can(tmp_path, capsys):
    plain = tmp_path / "plain.toml"
    plain.write_text("")
    rec = tmp_path / "m.log"
    _write_log(rec, machine_traffic(0.2))
    assert main(["play", str(rec), "--to", "can:virtual:m13-x", "--fast", "--config", str(plain),
                 "--only-machine"]) == 2
    assert "--only-machine: needs --config with a [can] section" in capsys.readouterr().err
    cfg = _config(tmp_path, "EHYDL")
    assert main(["record", "--from", "zenoh:hydraulics/**", "--out", str(tmp_path / "z.jsonl"),
                 "--config", str(cfg), "--duration", "0.1"]) == 2
    assert "its [can] section maps CAN frames, this is zenoh traffic" in capsys.readouterr().err
