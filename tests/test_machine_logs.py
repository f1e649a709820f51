"""Logs written by other tools: Vector event lines are events (counted by kind, never damage),
a missing ``End TriggerBlock`` is a note, ``.asc.gz`` and PCAN-View ``.trc`` are read; replay
exits 0 on python-can's own test logs when the installed package ships them, and on small
files of our own in the same dialects otherwise."""

from __future__ import annotations

import gzip
import subprocess
import sys
from pathlib import Path

import can
import pytest

from hydrotwin.adapters.can.recordings import asc_event_kind, open_reader

# A CANalyzer log in the dialect of python-can's test/data/logfile.asc and issue_1256.asc:
# chip status, Statistic:, J1939TP, error frames with details, CAN FD, and no End TriggerBlock.
VECTOR_ASC = """date Sam Sep 30 15:06:13.191 2017
base hex  timestamps absolute
internal events logged
// version 9.0.0
Begin Triggerblock Sam Sep 30 15:06:13.191 2017
   0.000000 Start of measurement
   0.015991 CAN 1 Status:chip status error active
   0.015991 CAN 2 Status:chip status error active
   1.015991 1  ErrorFrame
   2.015992 1  ErrorFrame ECC: 10100010
   2.501000 1  Statistic: D 0 R 0 XD 0 XR 0 E 0 O 0 B 0.00%
   2.501010 2  Statistic: D 0 R 0 XD 0 XR 0 E 0 O 0 B 0.00%
   3.015992 1  ErrorFrame Flags = 0xe CodeExt = 0x20a2 Code = 0x82 ID = 0 DLC = 0 Position = 5 Length = 11300
  17.876707 CAN 1 Status:chip status error passive - TxErr: 131 RxErr: 0
  17.876708 1  181             Rx   d 8 01 02 03 04 05 06 07 08
  17.876976 1  1CFF1021x       Rx   d 8 00 01 02 03 04 05 06 07
  20.105214 2  18EBFF00x       Rx   d 8 01 A0 0F A6 60 3B D1 40  Length = 273910 BitCount = 141 ID = 418119424x
  20.155119 2  J1939TP FEE3p     6 0 0 -> 0 Rx   d 23 A0 0F A6 60 3B D1 40 1F DE 80 25 DF C0 2B E1 00 4B FF FF 3C 0F 00 4B
  30.005071 CANFD   2 Rx        300                                   1 0 8  8 11 c2 03 00 00 00 00 00    0  0 00000000 0 0 0 0 0
  30.506898 CANFD   3 Rx   1C4D80A9x  ProcessorData                   1 0 f 64 a1 b2 c3 d4 e5 f6 07 18 29 3a 4b 5c 6d 7e 8f 90 a1 b2 c3 d4 e5 f6 07 18 29 3a 4b 5c 6d 7e 8f 90 a1 b2 c3 d4 e5 f6 07 18 29 3a 4b 5c 6d 7e 8f 90 a1 b2 c3 d4 e5 f6 07 18 29 3a 4b 5c 6d 7e 8f 90 a1 b2 c3 d4  0  0 00000000 0 0 0 0 0
"""
FRAMES = 5  # 181, 1CFF1021x, 18EBFF00x, and the two CAN FD frames


def python_can_test_logs() -> list[Path]:
    """python-can's own test logs, if the installed package ships them (the wheel does not)."""
    root = Path(can.__file__).resolve().parent
    found = []
    for d in (root / "test" / "data", root.parent / "test" / "data", root / "tests" / "data"):
        if d.is_dir():
            found += sorted(p for p in d.iterdir() if p.suffix in (".asc", ".blf", ".trc"))
    return found


def test_event_kinds():
    assert asc_event_kind("0.015991 CAN 1 Status:chip status error active") == "chip status"
    assert asc_event_kind("2.501000 1  Statistic: D 0 R 0 XD 0") == "statistic"
    assert asc_event_kind("20.155119 2  J1939TP FEE3p     6 0 0 -> 0 Rx   d 23 A0") == "J1939TP"
    assert asc_event_kind("3.015992 1  ErrorFrame Flags = 0xe CodeExt = 0x20a2") == "error frame"
    assert asc_event_kind("17.876708 1  181             Rx   d 8 01") is None


@pytest.mark.parametrize("gz", [False, True])
def test_vector_event_lines_are_events_and_no_end_is_a_note(tmp_path, gz):
    p = tmp_path / ("vector.asc.gz" if gz else "vector.asc")
    if gz:
        with gzip.open(p, "wt", encoding="ascii") as f:
            f.write(VECTOR_ASC)
    else:
        p.write_text(VECTOR_ASC)
    r = open_reader(p)
    msgs = list(r)
    assert r.damage == []
    data = [m for m in msgs if not m.is_error_frame]
    assert len(data) == FRAMES
    assert [len(m.data) for m in data if m.is_fd] == [8, 64]
    assert r.events["chip status"] == 3 and r.events["statistic"] == 2 and r.events["J1939TP"] == 1
    assert r.events["error frame"] == 3
    assert len(r.notes) == 1 and "End TriggerBlock" in r.notes[0]


def test_pcan_trc_read_like_python_can(tmp_path):
    msgs = [can.Message(timestamp=1000 + i * 0.01, arbitration_id=0x181 + (i % 3), is_extended_id=False,
                        data=bytes([i % 256] * (i % 9))) for i in range(40)]
    msgs.append(can.Message(timestamp=1001.0, arbitration_id=0x18FF1021, is_extended_id=True, data=b"\x01\x02\x03"))
    p = tmp_path / "pcan.trc"
    with can.io.TRCWriter(str(p)) as w:
        for m in msgs:
            w.on_message_received(m)
    r = open_reader(p)
    got = list(r)
    ref = list(can.io.TRCReader(str(p)))
    assert r.damage == [] and len(got) == len(ref) == 41
    assert [(m.arbitration_id, bytes(m.data), m.is_extended_id) for m in got] == \
        [(m.arbitration_id, bytes(m.data), m.is_extended_id) for m in ref]


def _replay(path: Path, tmp_path: Path) -> subprocess.CompletedProcess:
    (tmp_path / "s.json").unlink(missing_ok=True)
    return subprocess.run([sys.executable, "-m", "hydrotwin", "replay", str(path), "--fast",
                           "--summary", str(tmp_path / "s.json")],
                          capture_output=True, text=True, timeout=300)


def test_replay_foreign_logs_exit_0(tmp_path):
    """python-can's own logs when installed with them; our own files in their dialects always."""
    files = python_can_test_logs()
    (tmp_path / "vector.asc").write_text(VECTOR_ASC)
    with gzip.open(tmp_path / "vector.asc.gz", "wt", encoding="ascii") as f:
        f.write(VECTOR_ASC)
    with can.io.TRCWriter(str(tmp_path / "pcan.trc")) as w:
        for i in range(10):
            w.on_message_received(can.Message(timestamp=i * 0.01, arbitration_id=0x300, is_extended_id=False,
                                              data=b"\x00" * 8))
    files += [tmp_path / "vector.asc", tmp_path / "vector.asc.gz", tmp_path / "pcan.trc"]
    for p in files:
        r = _replay(p, tmp_path)
        assert r.returncode == 0, (p, r.stderr)
        assert "Traceback" not in r.stderr
    import json
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["frames"] == 10


def test_machine_recording_same_twin_from_log_trc_and_asc(tmp_path):
    """The shipped J1939 recording converted by python-can's own writers (.trc, .asc) replays
    through the mapping to the same summary as the .log.gz."""
    import json

    root = Path(__file__).resolve().parents[1]
    src = root / "recordings" / "example-j1939.log.gz"
    cfg = root / "configs" / "example-j1939.toml"
    msgs = list(can.LogReader(str(src)))[:7000]  # the first 33 s
    src = tmp_path / "ex.log"
    with can.Logger(str(src)) as w:
        for m in msgs:
            w.on_message_received(m)
    with can.io.TRCWriter(str(tmp_path / "ex.trc")) as w:
        for m in msgs:
            w.on_message_received(m)
    with can.io.ASCWriter(str(tmp_path / "ex.asc")) as w:
        for m in msgs:
            w.on_message_received(m)
    out = {}
    for p in (src, tmp_path / "ex.trc", tmp_path / "ex.asc"):
        s = tmp_path / f"{p.name}.json"
        r = subprocess.run([sys.executable, "-m", "hydrotwin", "replay", str(p), "--fast", "--quiet",
                            "--config", str(cfg), "--summary", str(s)], capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr
        d = json.loads(s.read_text())
        out[p.suffix] = (d["frames"], d["samples"], json.dumps(d["actuators"]["excavator-7/boom"]["alarms"]),
                         d["actuators"]["excavator-7/boom"]["payload_kg"])
    assert len(set(out.values())) == 1, out
    assert out[".log"][0] == len(msgs)
