"""Our Vector ASC / BLF parsers (adapters/can/vector_asc.py, vector_blf.py) and BLF writer
against an independent reference: python-can's public ``can.ASCReader`` / ``can.BLFReader``
read the same files (written by python-can's public writers, by ours, and by hand in the
dialects of Vector tools) and must give the same messages."""

import io
import shutil
import zlib

import can
import pytest

from hydrotwin.adapters.can import vector_blf
from hydrotwin.adapters.can.recordings import CanRecordingWriter, open_reader
from hydrotwin.adapters.can.vector_asc import asc_datetime_to_timestamp

T0 = 1_765_000_000.25  # a POSIX time (BLF's header holds only those)


def frames() -> list[can.Message]:
    """Classic standard/extended, every length, remote, error, CAN FD (BRS, ESI, every FD
    length, extended, remote), Rx and Tx, two channels."""
    out = []
    t = T0
    for n in range(9):
        t += 0.001_003
        out.append(can.Message(timestamp=t, arbitration_id=0x100 + n, data=bytes(range(n)),
                               is_extended_id=False, channel=0))
        t += 0.000_517
        out.append(can.Message(timestamp=t, arbitration_id=0x18FF0000 + n, is_extended_id=True,
                               data=bytes(range(200, 200 + n)), channel=1, is_rx=n % 2 == 0))
    out.append(can.Message(timestamp=t + 0.01, arbitration_id=0x7FF, is_remote_frame=True, dlc=4,
                           is_extended_id=False, channel=0))
    out.append(can.Message(timestamp=t + 0.02, arbitration_id=0x1ABCDEF, is_remote_frame=True,
                           dlc=0, is_extended_id=True, channel=1, is_rx=False))
    out.append(can.Message(timestamp=t + 0.03, is_error_frame=True, channel=0))
    t += 0.04
    for k, n in enumerate([0, 5, 8, 12, 16, 20, 24, 32, 48, 64]):
        t += 0.000_250
        out.append(can.Message(timestamp=t, arbitration_id=0x1F0 + k, is_fd=True, data=bytes((7 * i + k) % 256 for i in range(n)),
                               bitrate_switch=k % 2 == 1, error_state_indicator=k % 3 == 0,
                               is_extended_id=k % 2 == 0, channel=k % 2, is_rx=k % 4 != 1))
    return out


FIELDS = ("timestamp", "arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame",
          "is_fd", "bitrate_switch", "error_state_indicator", "dlc", "is_rx")


def assert_same(ours: list[can.Message], ref: list[can.Message]) -> None:
    assert len(ours) == len(ref) and ref
    for i, (a, b) in enumerate(zip(ours, ref)):
        for f in FIELDS:
            assert getattr(a, f) == getattr(b, f), (i, f, a, b)
        assert bytes(a.data or b"") == bytes(b.data or b""), (i, a, b)
        if a.channel is not None and b.channel is not None:
            assert a.channel == b.channel, (i, a, b)


def assert_like_sent(got: list[can.Message], sent: list[can.Message], tol: float) -> None:
    """What was written came back (times to ``tol``; remote frames carry no data)."""
    assert len(got) == len(sent)
    for a, b in zip(got, sent):
        assert abs(a.timestamp - b.timestamp) <= tol
        for f in ("arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame", "is_fd",
                  "bitrate_switch", "error_state_indicator", "is_rx", "channel"):
            assert getattr(a, f) == getattr(b, f), (f, a, b)
        if not b.is_remote_frame and not b.is_error_frame:
            assert bytes(a.data) == bytes(b.data) and a.dlc == b.dlc


def ours(path) -> list[can.Message]:
    r = open_reader(path)
    got = list(r)
    assert r.damage == []
    return got


def python_can_asc(path, **kw) -> list[can.Message]:
    with can.ASCReader(str(path), relative_timestamp=False, **kw) as rd:
        return list(rd)


def python_can_blf(path) -> list[can.Message]:
    with can.BLFReader(str(path)) as rd:
        return list(rd)


# ------------------------------------------------------------------------------------- ASC
def test_asc_written_by_python_can(tmp_path):
    p = tmp_path / "pc.asc"
    with can.ASCWriter(str(p)) as w:
        for m in frames():
            w.on_message_received(m)
    got = ours(p)
    assert_same(got, python_can_asc(p))
    # the Triggerblock date holds ms; an FD frame of no data is a remote frame in ASC
    keep = [i for i, m in enumerate(frames()) if not (m.is_fd and not m.data)]
    assert_like_sent([got[i] for i in keep], [frames()[i] for i in keep], 1e-3)


def test_asc_written_by_us(tmp_path):
    p = tmp_path / "ours.asc"
    with CanRecordingWriter(p) as w:
        for m in frames():
            w.write(m)
    assert_same(ours(p), python_can_asc(p))


# Hand-written in the dialects of Vector tools: decimal and hex base, 12-hour and 24-hour
# dates with and without fractions, German month names, symbolic FD names, trailing
# Length/BitCount/ID fields, remote frames with and without a DLC, error frames.
BODY_HEX = """\
   0.000000 Start of measurement
   0.001000 1  181             Rx   d 8 01 02 03 04 05 06 07 08  Length = 240000 BitCount = 124 ID = 385
   0.002000 2  18FEF100x       Tx   d 3 AA BB CC  Length = 1 BitCount = 2 ID = 419360000x
   0.003000 1  7FF             Rx   r 4
   0.003500 1  123             Rx   r
   0.004000 1  ErrorFrame
   0.005000 CANFD   1 Rx        1F1  FrameName              1 0 9 12 00 01 02 03 04 05 06 07 08 09 0A 0B   0  0  1000  0 0 0 0 0
   0.006000 CANFD   2 Tx   1ABCDEFx                          0 1 f 64 """ + " ".join(f"{i:02X}" for i in range(64)) + """   0 0 5000 0 0 0 0 0
   0.007000 CANFD   1 Rx        2A0                          1 1 8 0    0 0 1000 0 0 0 0 0
   0.008000 CANFD   1 Rx   ErrorFrame
   0.009000 1  0               Rx   d 0
"""
BODY_DEC = """\
   0.001000 1  385             Rx   d 8 1 2 3 4 5 6 7 255
   0.002000 1  419360000x      Tx   d 2 170 187
   0.003000 CANFD   1 Rx        497                          1 0 9 12 0 1 2 3 4 5 6 7 8 9 10 11   0 0 1000 0 0 0 0 0
"""
DATES = ["Tue Dec 15 08:45:35.123 pm 2026", "Tue Dec 15 20:45:35.123 2026",
         "Tue Dec 15 20:45:35 2026", "Tue Dec 15 08:45:35 am 2026", "Di Mär 3 09:01:02.500 2026",
         "Fr Okt 9 23:59:59.999 2026", "Mo Mai 4 00:00:00.001 2026", "Mi Dez 2 12:00:00.000 2026"]


@pytest.mark.parametrize("date", DATES)
@pytest.mark.parametrize("base", ["hex", "dec"])
def test_asc_vector_dialects(tmp_path, date, base):
    p = tmp_path / f"{base}.asc"
    text = (f"date {date}\nbase {base}  timestamps absolute\ninternal events logged\n"
            f"// version 13.0.0\nBegin Triggerblock {date}\n"
            + (BODY_HEX if base == "hex" else BODY_DEC) + "End TriggerBlock\n")
    p.write_text(text, encoding="utf-8")
    got = ours(p)
    assert_same(got, python_can_asc(p, encoding="utf-8"))
    assert len(got) == (10 if base == "hex" else 3)
    # the date, independently: the timestamps count from it (local time, as Vector writes)
    assert got[0].timestamp == pytest.approx(asc_datetime_to_timestamp(date.split(None, 1)[1]) + 0.001,
                                             abs=1e-9)


def test_asc_hex_frames_decoded_as_written():
    """The parser alone, against the values written into BODY_HEX by hand."""
    from hydrotwin.adapters.can.vector_asc import AscLineParser
    rd = AscLineParser()
    msgs = [m for m in (rd.parse(ln.strip()) for ln in BODY_HEX.splitlines()) if m is not None]
    a, b, r4, r0, err, fd12, fd64, fdr, fderr, empty = msgs
    assert (a.arbitration_id, a.channel, bytes(a.data), a.is_extended_id) == (0x181, 0, bytes(range(1, 9)), False)
    assert (b.arbitration_id, b.channel, b.is_rx, b.is_extended_id, bytes(b.data)) == (0x18FEF100, 1, False, True, b"\xaa\xbb\xcc")
    assert (r4.is_remote_frame, r4.dlc, r0.is_remote_frame) == (True, 4, True)
    assert err.is_error_frame and fderr.is_error_frame and fderr.is_fd
    assert (fd12.is_fd, fd12.bitrate_switch, fd12.error_state_indicator, bytes(fd12.data)) == (True, True, False, bytes(range(12)))
    assert (fd64.arbitration_id, fd64.is_extended_id, fd64.is_rx, fd64.error_state_indicator, bytes(fd64.data)) == (
        0x1ABCDEF, True, False, True, bytes(range(64)))
    assert fdr.is_remote_frame and fdr.dlc == 8 and empty.dlc == 0 and bytes(empty.data) == b""
    assert [m.timestamp for m in msgs] == [0.001, 0.002, 0.003, 0.0035, 0.004, 0.005, 0.006, 0.007, 0.008, 0.009]


def test_asc_bad_date_is_one_damage_line(tmp_path):
    p = tmp_path / "bad.asc"
    p.write_text("date Tue Dec 15 20:45:35.123 2026\nbase hex  timestamps absolute\n"
                 "Begin Triggerblock Tue Dcm 15 20:45:35 2026\n   0.001000 1  181  Rx   d 1 01\n"
                 "End TriggerBlock\n", encoding="ascii")
    r = open_reader(p)
    assert len(list(r)) == 1
    assert [d.where for d in r.damage] == [f"{p}:3"] and "bad date" in r.damage[0].reason


# ------------------------------------------------------------------------------------- BLF
@pytest.mark.parametrize("kw", [{}, {"max_container_size": 200}, {"compression_level": 0}],
                         ids=["default", "split-objects", "stored"])
def test_blf_written_by_python_can(tmp_path, kw):
    """python-can writes CAN_MESSAGE, CAN_FD_MESSAGE and CAN_ERROR_EXT objects; small
    containers split objects over two containers (the tail)."""
    p = tmp_path / "pc.blf"
    with can.BLFWriter(str(p), **kw) as w:
        for m in frames():
            w.on_message_received(m)
    got = ours(p)
    assert_same(got, python_can_blf(p))
    assert_like_sent([m for m in got if not m.is_error_frame],
                     [m for m in frames() if not m.is_error_frame], 2e-6)


@pytest.mark.parametrize("container", [128 * 1024, 200])
def test_blf_written_by_us(tmp_path, container, monkeypatch):
    """Ours writes CAN_MESSAGE2, CAN_FD_MESSAGE_64 and CAN_ERROR_EXT objects."""
    monkeypatch.setattr(vector_blf.BlfWriter, "max_container_size", container)
    p = tmp_path / "ours.blf"
    with CanRecordingWriter(p) as w:
        for m in frames():
            w.write(m)
    ref = python_can_blf(p)
    assert_same(ours(p), ref)
    assert_like_sent([m for m in ref if not m.is_error_frame],
                     [m for m in frames() if not m.is_error_frame], 2e-6)
    with can.BLFReader(str(p)) as rd:
        assert rd.object_count == len(frames()) and rd.file_size == p.stat().st_size


def test_blf_flush_makes_a_whole_file(tmp_path):
    """After a flush (no stop: as after a kill -9) python-can reads every frame so far, and
    the header counts them."""
    p = tmp_path / "open.blf"
    raw = open(p, "wb")
    w = vector_blf.BlfWriter(raw)
    try:
        for m in frames()[:10]:
            w.on_message_received(m)
        w.flush()
        copy = tmp_path / "copy.blf"
        shutil.copyfile(p, copy)
        for m in frames()[10:]:
            w.on_message_received(m)
    finally:
        w.stop()
    with can.BLFReader(str(copy)) as rd:
        assert rd.object_count == 10
        got = list(rd)
    assert_like_sent(got, frames()[:10], 2e-6)
    assert_same(ours(copy), got)
    assert_same(ours(p), python_can_blf(p))


def test_blf_skips_other_objects_as_python_can(tmp_path):
    """A global marker (python-can's log_event) between frames is no message for either."""
    p = tmp_path / "marker.blf"
    with can.BLFWriter(str(p)) as w:
        for i, m in enumerate(frames()):
            w.on_message_received(m)
            if i % 7 == 0:
                w.log_event(f"mark {i}", m.timestamp)
    assert_same(ours(p), python_can_blf(p))


def test_blf_parser_keeps_split_object_for_next_container():
    buf = io.BytesIO()
    w = vector_blf.BlfWriter(buf, compression_level=0)  # a stored container: its bytes are the object
    w.on_message_received(can.Message(timestamp=T0, arbitration_id=0x181, data=b"\x01\x02", is_extended_id=False))
    w.flush()
    obj = buf.getvalue()[vector_blf.FILE_HEADER_SIZE + vector_blf.OBJ_BASE.size + vector_blf.CONTAINER.size:]
    assert obj[:4] == b"LOBJ" and len(obj) == 16 + 16 + 24
    rd = vector_blf.BlfObjectParser(0.0)
    assert list(rd.parse_container(obj[:20])) == [] and rd.tail == obj[:20]
    (m,) = rd.parse_container(obj[20:])
    assert rd.tail == b"" and m.arbitration_id == 0x181 and bytes(m.data) == b"\x01\x02"


@pytest.mark.parametrize("ms", [0, 5, 50, 999])
def test_asc_written_by_us_keeps_the_milliseconds(tmp_path, ms):
    """The Triggerblock date holds ms in three digits (python-can 4.6.1's writer drops the
    leading zeros: 5 ms read back as 500 ms)."""
    p = tmp_path / "ms.asc"
    t0 = 1_765_000_000 + ms / 1000 + 0.0004
    with CanRecordingWriter(p) as w:
        w.write(can.Message(timestamp=t0, arbitration_id=0x181, data=b"\x01", is_extended_id=False))
    assert f".{ms:03d} " in p.read_text(encoding="ascii").splitlines()[3]
    (got,) = ours(p)
    (ref,) = python_can_asc(p)
    assert abs(got.timestamp - t0) <= 1e-3 and got.timestamp == ref.timestamp


def _python_can_line(tmp_path, line: str):
    """python-can's ASCReader on a file of one frame line: its message, 'error' if it raises,
    None if it skips the line."""
    p = tmp_path / "one.asc"
    p.write_text("base hex  timestamps absolute\ninternal events logged\n" + line + "\n", encoding="ascii")
    try:
        got = python_can_asc(p)
    except (ValueError, IndexError, KeyError, TypeError):
        return "error"
    assert len(got) <= 1
    return got[0] if got else None


def test_asc_mutated_lines_like_python_can(tmp_path):
    """Frame lines with a token dropped, doubled or replaced: where python-can gives a message
    ours gives the same one, where it raises ours raises (reported as damage), where it skips
    the line ours gives no message (or reports it: a frame line cut short)."""
    import random

    from hydrotwin.adapters.can.vector_asc import AscLineParser
    rng = random.Random(12)
    pool = ["x", "ZZ", "100", "Rx", "Tx", "r", "R", "d", "1", "0", "f", "9", "ErrorFrame", "CANFD",
            "-1", "1F", "12", "64", "7FFx", "Name", "=", "1a", "+1", "0x1"]
    lines = [ln.split(None, 1)[1] for ln in BODY_HEX.splitlines()[1:]]
    n_msg = n_err = 0
    for k in range(240):
        toks = rng.choice(lines).split()
        i = rng.randrange(len(toks))
        op = rng.choice(["drop", "double", "replace", "cut"])
        if op == "drop":
            del toks[i]
        elif op == "double":
            toks.insert(i, toks[i])
        elif op == "replace":
            toks[i] = rng.choice(pool)
        else:
            toks = toks[:i + 1]
        line = "0.001000 " + " ".join(toks)
        ref = _python_can_line(tmp_path, line)
        try:
            got = AscLineParser().parse(line)
        except (ValueError, IndexError, KeyError, TypeError):
            got = "error"
        if isinstance(ref, can.Message):
            n_msg += 1
            assert isinstance(got, can.Message), line
            assert_same([got], [ref])
        elif ref == "error":
            n_err += 1
            assert got == "error", line
        else:  # skipped by python-can: no message here either (a damage line if broken)
            assert got in (None, "error"), line
    assert n_msg > 40 and n_err > 20  # both kinds were tried


def _obj(obj_type: int, payload: bytes, ticks: int, version: int = 1, unit: int = 2) -> bytes:
    """One BLF object as Vector tools write them (v1 or v2 header, 10 us or 1 ns ticks)."""
    V = vector_blf
    head = V.OBJ_V1.pack(unit, 0, 0, ticks) if version == 1 else V.OBJ_V2.pack(unit, 0, 0, ticks)
    size = V.OBJ_BASE.size + len(head) + len(payload)
    return (V.OBJ_BASE.pack(b"LOBJ", V.OBJ_BASE.size + len(head), version, size, obj_type) + head
            + payload + b"\x00" * (-size % 4))


def test_blf_objects_of_vector_tools_like_python_can(tmp_path):
    """v2 object headers, 10 us ticks, CAN_FD_MESSAGE_64 with fewer data bytes than valid
    (zero-padded) and with an ext data offset, objects python-can does not read (skipped),
    and objects split over stored and zlib containers."""
    V = vector_blf
    fd64 = V.CAN_FD_MSG64.pack(2, 9, 12, 0, 0x80000123, 0, V.FD64_EDL | V.FD64_BRS, 0, 0, 0, 0, 0, 1, 0, 0)
    objs = [
        _obj(V.CAN_MESSAGE, V.CAN_MSG.pack(1, 0, 8, 0x181, bytes(range(8))), 100),
        _obj(V.CAN_MESSAGE2, V.CAN_MSG.pack(2, V.DIR_TX, 3, 0x80001234, b"abc") + bytes(8), 12_345, version=2),
        _obj(V.CAN_MESSAGE, V.CAN_MSG.pack(1, V.REMOTE_FLAG, 4, 0x7FF, bytes(8)), 777, unit=1),
        _obj(999, b"not a frame" + bytes(9), 800),
        _obj(V.CAN_FD_MESSAGE_64, fd64 + bytes(range(12)), 1_000_000_007),
        _obj(V.CAN_FD_MESSAGE_64, fd64 + bytes(range(5)), 1_000_000_008),  # 12 valid, 5 present
        _obj(V.CAN_FD_MESSAGE_64, fd64[:-6] + bytes([1, 84]) + bytes(4) + bytes(range(12)) + bytes(16), 1_000_000_009),
        _obj(V.CAN_FD_MESSAGE, V.CAN_FD_MSG.pack(1, 0, 10, 0x55, 0, 0, V.FD_EDL | V.FD_ESI, 16, bytes(range(16))), 5),
        _obj(V.CAN_ERROR_EXT, V.CAN_ERROR_EXT_STRUCT.pack(1, 0, 0, 0, 0, 2, 0, 0x100, 0, b"\x01\x02"), 6),
    ]
    body = b"".join(objs)
    cut = [0, 37, 150, 151, len(body) - 30, len(body)]  # containers cut inside objects
    out = bytearray()
    for k, (a, b) in enumerate(zip(cut, cut[1:])):
        chunk = body[a:b]
        data, method = (zlib.compress(chunk), V.ZLIB_DEFLATE) if k % 2 else (chunk, V.NO_COMPRESSION)
        size = V.OBJ_BASE.size + V.CONTAINER.size + len(data)
        out += (V.OBJ_BASE.pack(b"LOBJ", V.OBJ_BASE.size, 1, size, V.LOG_CONTAINER)
                + V.CONTAINER.pack(method, len(chunk)) + data + b"\x00" * (size % 4))
    start = (2026, 12, 2, 15, 20, 45, 35, 123)  # SYSTEMTIME (year, month, weekday, day, ...), UTC
    header = V.FILE_HEADER.pack(b"LOGG", V.FILE_HEADER_SIZE, 5, 0, 0, 0, 2, 6, 8, 1,
                                V.FILE_HEADER_SIZE + len(out), 0, len(objs), 0, *start, *start)
    p = tmp_path / "vector.blf"
    p.write_bytes(header + bytes(V.FILE_HEADER_SIZE - len(header)) + bytes(out))
    got = ours(p)
    assert_same(got, python_can_blf(p))
    assert len(got) == 8 and [bytes(m.data) for m in got[3:6]] == [bytes(range(12)), bytes(range(5)) + bytes(7),
                                                                   bytes(range(12))]
    # 10 us ticks against ns ticks (to the resolution of a float64 POSIX time)
    assert got[2].timestamp - got[0].timestamp == pytest.approx(777e-5 - 100e-9, abs=1e-6)
    assert got[0].timestamp == pytest.approx(1_797_367_535.123 + 100e-9, abs=1e-6)  # 2026-12-15 20:45:35.123 UTC
