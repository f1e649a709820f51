"""CAN recordings: round trips through every format, independent readers, damage located."""

from __future__ import annotations

import gzip
import shutil
import subprocess
import time

import can
import cantools
import pytest

from hydrotwin.adapters.can.codec import encode, encode_drive
from hydrotwin.adapters.can.layout import DBC_PATH
from hydrotwin.adapters.can.recordings import CanRecordingWriter, open_reader, read_recording, segment_paths
from hydrotwin.twin.sample import Sample

FORMATS = ["log", "log.gz", "asc", "blf", "mf4"]
# absolute timestamp precision per format (s): candump 1 us; ASC's header date holds ms only
# (times relative to the first frame are to 1 us); BLF 1 ns; MF4 float64 seconds
ABS_TOL = {"log": 1e-6, "log.gz": 1e-6, "asc": 1e-3, "blf": 1e-6, "mf4": 1e-6}
REL_TOL = {"log": 2e-6, "log.gz": 2e-6, "asc": 2e-6, "blf": 2e-6, "mf4": 2e-6}


def frames(n=3000, t0=None):
    t0 = time.time() if t0 is None else t0
    out = []
    for i in range(n):
        s = Sample(t_s=t0 + i * 1e-3, seq=i, p_pump_pa=100e5 + i, p_cyl_pa=50e5, p_tank_pa=1e5, x_m=0.1,
                   q_pump_m3_per_s=1e-3, valve_cmd=0.3, t_oil_c=40.0, n_shaft_rad_per_s=150.0, tq_shaft_nm=30.0)
        out += encode(s, 1)
        if i % 10 == 0:
            out.append(encode_drive(s, 1, i // 10, timestamp=s.t_s + 2e-4))
    t = out[-1].timestamp
    out.append(can.Message(timestamp=t + 0.01, arbitration_id=0x1ABCDEF, data=b"\x01\x02", is_extended_id=True))
    out.append(can.Message(timestamp=t + 0.02, arbitration_id=0x181, is_remote_frame=True, dlc=8,
                           is_extended_id=False))
    out.append(can.Message(timestamp=t + 0.03, is_error_frame=True))
    out.append(can.Message(timestamp=t + 0.04, arbitration_id=0x181, data=bytes(range(12)), is_fd=True,
                           is_extended_id=False))
    return out


def same_frame(a: can.Message, b: can.Message) -> bool:
    if a.is_error_frame or b.is_error_frame:
        return a.is_error_frame == b.is_error_frame
    return (a.arbitration_id == b.arbitration_id and a.is_extended_id == b.is_extended_id
            and a.is_remote_frame == b.is_remote_frame and a.is_fd == b.is_fd
            and (a.is_remote_frame or bytes(a.data) == bytes(b.data)))


def write(path, msgs, **kw):
    with CanRecordingWriter(path, **kw) as w:
        for m in msgs:
            w.write(m)
    return w


@pytest.mark.parametrize("fmt", FORMATS)
def test_round_trip_every_format(tmp_path, fmt):
    msgs = frames()
    p = tmp_path / f"rec.{fmt}"
    write(p, msgs)
    got, damage = read_recording(p)
    assert damage == []
    assert len(got) == len(msgs)
    assert all(same_frame(a, b) for a, b in zip(msgs, got))
    assert max(abs(a.timestamp - b.timestamp) for a, b in zip(msgs, got)) <= ABS_TOL[fmt]
    rel = max(abs((a.timestamp - msgs[0].timestamp) - (b.timestamp - got[0].timestamp)) for a, b in zip(msgs, got))
    assert rel <= REL_TOL[fmt]


@pytest.mark.parametrize("fmt", FORMATS)
def test_python_can_logreader_reads_what_we_wrote(tmp_path, fmt):
    msgs = frames(500)
    p = tmp_path / f"rec.{fmt}"
    write(p, msgs)
    theirs = list(can.LogReader(str(p)))
    ours, _ = read_recording(p)
    assert len(theirs) == len(ours) == len(msgs)
    assert all(same_frame(a, b) for a, b in zip(theirs, ours))


def test_log_decoded_by_cantools(tmp_path):
    msgs = frames(200)
    p = tmp_path / "rec.log"
    write(p, msgs)
    db = cantools.database.load_file(str(DBC_PATH))
    n = 0
    for m in can.LogReader(str(p)):
        if m.arbitration_id == 0x181 and not m.is_extended_id and not m.is_remote_frame and len(m.data) == 8:
            d = db.decode_message(0x181, m.data)
            assert d["p_pump"] == pytest.approx(100.0, abs=0.02) and d["status"] == 0
            n += 1
    assert n == 200


@pytest.mark.skipif(shutil.which("log2asc") is None, reason="can-utils not installed")
def test_can_utils_log2asc_reads_our_log(tmp_path):
    msgs = [m for m in frames(300) if not (m.is_fd or m.is_error_frame)]
    p = tmp_path / "rec.log"
    write(p, msgs)
    out = tmp_path / "conv.asc"
    subprocess.run(["log2asc", "-I", str(p), "-O", str(out), "can0"], check=True, timeout=60)
    got = [m for m in can.ASCReader(str(out))]
    assert len(got) == len(msgs)
    assert all(same_frame(a, b) for a, b in zip(msgs, got))


# ---------------------------------------------------------------------------------- damage
@pytest.mark.parametrize("fmt", ["log", "asc"])
def test_text_garbage_lines_reported_by_line_number_and_skipped(tmp_path, fmt):
    msgs = frames(300)
    p = tmp_path / f"rec.{fmt}"
    write(p, msgs)
    lines = p.read_bytes().split(b"\n")
    k = len(lines) // 2
    lines[k] = b"\xffgarbage\x00line"
    lines[k + 3] = b"(12.5) can0 181#ZZ"
    p.write_bytes(b"\n".join(lines))
    got, damage = read_recording(p)
    assert [d.where for d in damage] == [f"{p}:{k + 1}", f"{p}:{k + 4}"]
    assert len(got) == len(msgs) - 2


@pytest.mark.parametrize("fmt", FORMATS)
def test_truncated_file_read_up_to_damage(tmp_path, fmt):
    msgs = frames(3000)
    p = tmp_path / f"rec.{fmt}"
    write(p, msgs, flush_interval_s=0.05)
    data = p.read_bytes()
    cut = len(data) * 2 // 3
    q = tmp_path / f"cut.{fmt}"
    q.write_bytes(data[:cut])
    got, damage = read_recording(q)
    assert damage, "truncation must be reported"
    assert all(same_frame(a, b) for a, b in zip(msgs, got))  # a prefix of what was written
    if fmt == "mf4":  # MF4 is not a stream: all or nothing (documented)
        assert got == [] and damage[0].where == f"{q}@0"
        return
    assert 0 < len(got) < len(msgs)
    if fmt in ("log", "asc"):
        nl = data[:cut].count(b"\n")
        assert damage[0].where == f"{q}:{nl + 1}"
    else:
        off = int(damage[0].where.rsplit("@", 1)[1])
        assert 0 < off <= cut


@pytest.mark.parametrize("fmt", ["log.gz", "blf", "mf4"])
def test_corrupt_binary_reported_with_offset(tmp_path, fmt):
    msgs = frames(3000, t0=1.7e9)
    p = tmp_path / f"rec.{fmt}"
    write(p, msgs)
    data = bytearray(p.read_bytes())
    i = len(data) // 2
    data[i:i + 64] = b"\xa5" * 64
    q = tmp_path / f"bad.{fmt}"
    q.write_bytes(bytes(data))
    got, damage = read_recording(q)
    assert damage
    off = int(damage[0].where.rsplit("@", 1)[1])
    assert 0 <= off <= len(data)
    if fmt != "mf4":  # frames before the damaged place are read
        assert len(got) > 0 and all(same_frame(a, b) for a, b in zip(msgs[:100], got[:100]))


def test_rotation_by_size_and_time(tmp_path):
    msgs = frames(3000)
    p = tmp_path / "rot.log"
    w = write(p, msgs, rotate_bytes=50_000)
    assert len(w.paths) > 2 and segment_paths(p) == w.paths
    got, damage = read_recording(p)
    assert damage == [] and len(got) == len(msgs) and all(same_frame(a, b) for a, b in zip(msgs, got))
    q = tmp_path / "rot.blf"
    with CanRecordingWriter(q, rotate_s=0.2) as w:
        for m in msgs[:50]:
            w.write(m)
        time.sleep(0.45)  # quiet bus: the flusher rotates on time
        for m in msgs[50:100]:
            w.write(m)
    assert len(w.paths) >= 2
    got, damage = read_recording(q)
    assert damage == [] and len(got) == 100


def test_gzip_log_is_plain_gzip(tmp_path):
    msgs = frames(100)
    p = tmp_path / "a.log.gz"
    write(p, msgs)
    text = gzip.decompress(p.read_bytes()).decode()
    assert text.count("\n") == len(msgs) and text.startswith("(")


def test_reader_is_one_interface(tmp_path):
    for fmt in FORMATS:
        p = tmp_path / f"x.{fmt}"
        write(p, frames(10))
        r = open_reader(p)
        assert sum(1 for _ in r) == 25 and r.damage == [] and r.records == 25


def test_log_arrays_in_small_blocks_equal_the_whole(tmp_path):
    """Replay reads a .log block by block: the blocks joined are the whole file's frames, the
    damage is the same and named by line, and the span comes from the file's two ends."""
    import numpy as np

    from hydrotwin.adapters.can.recordings import iter_log_arrays, log_span_s, read_log_arrays
    msgs = frames(2000)
    p = tmp_path / "f.log"
    write(p, msgs)
    n = len(p.read_bytes().splitlines())
    with open(p, "ab") as f:
        f.write(b"garbage\n(9.0) can0 181#0102030405060708\n(9.1) can0 181#01")
    whole, damage = read_log_arrays(p)
    small: list = []
    parts = list(iter_log_arrays(p, small, chunk_bytes=1000))
    assert len(parts) > 20
    joined = [np.concatenate([q[i] for q in parts]) for i in range(5)]
    assert all(np.array_equal(a, b) for a, b in zip(whole, joined))
    assert small == damage and len(damage) == 2
    assert [d.where for d in damage] == [f"{p}:{n + 1}", f"{p}:{n + 3}"]
    assert log_span_s(p) == pytest.approx(msgs[-1].timestamp - msgs[0].timestamp, abs=1e-5)
    assert log_span_s(tmp_path / "none.log") is None


def test_log_arrays_of_one_line_length_equal_the_reader_path(tmp_path):
    """Chunks whose lines all have one length (a logger's usual output) are parsed as the bytes
    of the chunk reshaped. The arrays equal the line-by-line reader's, clean or with lines of
    the same length damaged anywhere (a paren, a digit, the dot, the interface, an id or data
    nibble, the R/T suffix): those go to the reader's parser and are named by line."""
    import random

    import numpy as np

    from hydrotwin.adapters.can.frame_batch import flags_of
    from hydrotwin.adapters.can.recordings import iter_log_arrays

    rng = random.Random(7)
    lines = [f"({1800000000 + i * 1e-3:.6f}) can0 {rng.choice((0x181, 0x281, 0x7FF, 0x0A0)):03X}#"
             f"{rng.getrandbits(64):016X} {rng.choice('RT')}".encode() for i in range(3000)]
    assert len({len(ln) for ln in lines}) == 1
    clean = tmp_path / "clean.log"
    clean.write_bytes(b"\n".join(lines) + b"\n")
    bad = list(lines)
    spots = {}  # line index -> the column damaged, a byte the reader refuses there
    for k in rng.sample(range(len(lines)), 40):
        col, byte = rng.choice(((0, b"["), (5, b"x"), (11, b","), (19, b"]"), (21, b" "),
                                (27, b"G"), (30, b"g"), (45, b"Q"), (46, b"-")))
        bad[k] = bad[k][:col] + byte + bad[k][col + 1:]
        spots[k] = col
    damaged = tmp_path / "damaged.log"
    damaged.write_bytes(b"\n".join(bad) + b"\n")
    for p in (clean, damaged):
        for chunk in (1 << 20, 4000):  # one chunk; many, each of one line length
            dmg: list = []
            parts = list(iter_log_arrays(p, dmg, chunk_bytes=chunk))
            got = [np.concatenate([q[i] for q in parts]) for i in range(5)]
            reader = open_reader(p)
            want = flags_of(list(reader))
            assert all(np.array_equal(a, b) and a.dtype == b.dtype for a, b in zip(got, want)), p
            assert dmg == reader.damage
    assert len(got[0]) == len(lines) - len(dmg) and len(dmg) > 0
    assert {d.where for d in dmg} <= {f"{damaged}:{k + 1}" for k in spots}


def test_read_log_arrays_equals_reader_path(tmp_path):
    import numpy as np

    from hydrotwin.adapters.can.assembler import SampleAssembler
    from hydrotwin.adapters.can.frame_batch import decode_frame_batch, flags_of
    from hydrotwin.adapters.can.recordings import read_log_arrays
    msgs = frames(500)
    p = tmp_path / "f.log.gz"
    write(p, msgs)
    with gzip.open(p, "ab") as f:  # a second gzip member with odd and bad lines
        f.write(b"(5.0) can0 FFF#00\n(5.1) can0 181#001\n(5.2) can0 18100000#01 R\n(5.3) can0 181#R8 T\n"
                b"garbage\n(5.4) can0 181#0102030405060708090A\n(5.5) can0 7FF# R\n")
    arrays, damage = read_log_arrays(p)
    reader = open_reader(p)
    ref = flags_of(list(reader))
    assert all(np.array_equal(a, b) for a, b in zip(arrays, ref))
    assert damage == reader.damage and len(damage) == 4
    blk = decode_frame_batch(*arrays[:4], node=1, flags=arrays[4])
    asm = SampleAssembler(1)
    out = list(asm.feed_all(read_recording(p)[0]))
    assert len(blk) == len(out) == 500 and blk.rejects == +asm.rejects
