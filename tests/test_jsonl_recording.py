"""Zenoh telemetry recordings (.jsonl / .jsonl.gz): exact round trip, rotation, damage reports,
and a writer killed with SIGKILL leaving a file readable up to <= 1 s before the kill."""

import gzip
import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from hydrotwin.adapters.errors import DamagedInput, UserError
from hydrotwin.adapters.zenoh.jsonl_recording import (
    FORMAT, JsonlRecordingReader, JsonlRecordingWriter, read_recording, segment_path, segment_paths,
)
from hydrotwin.adapters.recording_base import Damage, RecordingReader, ZenohRecord, damage_error
from hydrotwin.adapters.zenoh.telemetry import TelemetryDecoder, encode_samples
from hydrotwin.twin.sample import Sample

KEY = "hydraulics/m1/boom/telemetry"


def records(n=300, extras=True):
    out = [ZenohRecord(1_700_000_000.0 + i * 0.01, KEY,
                       encode_samples(Sample(t_s=i * 0.01, seq=i, x_m=i * 1e-4)))
           for i in range(n)]
    if not extras:
        return out
    # payloads that must survive byte for byte: bad JSON, non-ASCII, newlines, binary
    out += [ZenohRecord(1_700_000_010.0, KEY, b'{"seq":1,"t":NaN}'),
            ZenohRecord(1_700_000_010.5, KEY, "{\"x\":\"\u00fc\u2028\\n\"}\n\r".encode()),
            ZenohRecord(1_700_000_011.0, KEY, b"\xff\x00\x80binary\n"),
            ZenohRecord(1_700_000_011.5, KEY, b""),
            ZenohRecord(1_700_000_012.0, "hydraulics/m2/arm/telemetry",
                        encode_samples([Sample(t_s=1.0, seq=5), Sample(t_s=1.1, seq=6)]))]
    return out


@pytest.mark.parametrize("suffix", [".jsonl", ".jsonl.gz"])
def test_round_trip_identical(tmp_path, suffix):
    path = tmp_path / f"run{suffix}"
    recs = records()
    with JsonlRecordingWriter(path, header={"source": "zenoh:hydraulics/**"}) as w:
        for r in recs:
            w.write(r)
    r = JsonlRecordingReader(path)
    assert isinstance(r, RecordingReader)
    assert list(r) == recs
    assert r.damage == [] and r.records == len(recs)
    assert r.header["format"] == FORMAT and r.header["version"] == 1
    assert r.header["source"] == "zenoh:hydraulics/**"
    # the recorded payloads replay through the same decoder as live data
    d = TelemetryDecoder()
    got = [s for rec in JsonlRecordingReader(path) for s in d.decode_record(rec)]
    assert [s.seq for s in got] == list(range(300)) + [5, 6]
    assert d.rejected == {"nan_or_infinity": 1, "missing_seq": 1, "not_utf8": 1,
                          "invalid_json": 1}


def test_gz_is_standard_gzip_and_plain_is_json_lines(tmp_path):
    recs = records(20)
    for suffix in (".jsonl", ".jsonl.gz"):
        p = tmp_path / f"a{suffix}"
        with JsonlRecordingWriter(p) as w:
            for r in recs:
                w.write(r)
    plain = (tmp_path / "a.jsonl").read_bytes()
    assert gzip.decompress((tmp_path / "a.jsonl.gz").read_bytes()).count(b"\n") == plain.count(b"\n")
    lines = plain.decode().splitlines()
    assert json.loads(lines[0])["format"] == FORMAT
    first = json.loads(lines[1])
    assert set(first) == {"rt", "key", "payload"} and first["payload"].encode() == recs[0].payload
    assert "payload_b64" in json.loads(lines[1 + 22])  # the binary payload


@pytest.mark.parametrize("suffix", [".jsonl", ".jsonl.gz"])
def test_rotation_by_size(tmp_path, suffix):
    path = tmp_path / f"rot{suffix}"
    recs = records(2000, extras=False)
    with JsonlRecordingWriter(path, rotate_bytes=50_000) as w:
        for r in recs:
            w.write(r)
    assert len(w.paths) >= 4 and w.paths == segment_paths(path)
    assert w.paths[1] == tmp_path / f"rot.001{suffix}"
    heads = [JsonlRecordingReader(p) for p in w.paths]
    for i, h in enumerate(heads):
        list(h)
        assert h.header["segment"] == i and h.damage == []
    got, damage = read_recording(path)
    assert got == recs and damage == []


def test_rotation_by_time(tmp_path):
    path = tmp_path / "t.jsonl"
    with JsonlRecordingWriter(path, rotate_s=0.2) as w:
        w.write(records(1)[0])
        time.sleep(0.3)
        w.write(records(2)[1])
    assert w.paths == [path, segment_path(path, 1)]
    assert read_recording(path)[0] == records(2)[:2]


def test_refuses_to_overwrite(tmp_path):
    p = tmp_path / "x.jsonl"
    p.write_text("keep me")
    with pytest.raises(UserError, match="exists"):
        JsonlRecordingWriter(p)
    assert p.read_text() == "keep me"


def _write(tmp_path, name, n=50):
    p = tmp_path / name
    with JsonlRecordingWriter(p) as w:
        for r in records(n, extras=False):
            w.write(r)
    return p


def test_garbage_and_binary_lines_are_skipped_with_line_numbers(tmp_path):
    p = _write(tmp_path, "g.jsonl", 10)
    lines = p.read_bytes().split(b"\n")
    lines.insert(3, b"this is garbage")
    lines.insert(6, b"\x00\xff\xfe\x81 binary noise \x9c")
    lines.insert(8, b'{"rt": 1.0, "key": "k"}')
    lines.insert(9, b"[1,2,3]")
    lines.insert(10, b'{"rt": NaN, "key": "k", "payload": ""}')
    lines.insert(11, b"")
    p.write_bytes(b"\n".join(lines))
    r = JsonlRecordingReader(p)
    got = list(r)
    assert got == records(10, extras=False)
    assert [d.where for d in r.damage] == [f"{p}:{n}" for n in (4, 7, 9, 10, 11, 12)]
    assert "not JSON" in r.damage[0].reason and "binary" in r.damage[1].reason
    assert "payload" in r.damage[2].reason and "not a JSON object" in r.damage[3].reason


def test_truncated_last_line(tmp_path):
    p = _write(tmp_path, "t.jsonl", 10)
    data = p.read_bytes()
    p.write_bytes(data[:-7])
    r = JsonlRecordingReader(p)
    assert list(r) == records(10, extras=False)[:-1]
    assert r.damage == [Damage(f"{p}:11", "truncated last line (writer killed or file cut)")]


def test_truncated_gz(tmp_path):
    p = _write(tmp_path, "t.jsonl.gz", 2000)
    data = p.read_bytes()
    cut = len(data) // 2
    p.write_bytes(data[:cut])
    r = JsonlRecordingReader(p)
    got = list(r)
    assert 0 < len(got) < 2000 and got == records(2000, extras=False)[:len(got)]
    wheres = [d.where for d in r.damage]
    assert f"{p}@{cut}" in wheres and "truncated" in r.damage[0].reason


def test_corrupt_gz_reports_byte_offset(tmp_path):
    p = _write(tmp_path, "c.jsonl.gz", 3000)
    data = bytearray(p.read_bytes())
    at = len(data) // 2
    data[at:at + 40] = b"\xff" * 40
    p.write_bytes(bytes(data))
    r = JsonlRecordingReader(p)
    got = list(r)
    assert got[:10] == records(10, extras=False)  # read up to the damage
    gz = [d for d in r.damage if "@" in d.where]
    assert len(gz) == 1 and "corrupt" in gz[0].reason
    off = int(gz[0].where.rsplit("@", 1)[1])
    assert at - 64 * 1024 <= off <= len(data)


@pytest.mark.parametrize("name", ["e.jsonl", "e.jsonl.gz"])
def test_empty_file(tmp_path, name):
    p = tmp_path / name
    p.write_bytes(b"")
    r = JsonlRecordingReader(p)
    assert list(r) == [] and len(r.damage) == 1 and "empty file" in r.damage[0].reason


@pytest.mark.parametrize("content,words", [
    (b"(1.0) vcan0 123#DEADBEEF\n(1.1) vcan0 123#00\n", "no hydrotwin header"),
    (b'{"format":"something-else","version":1}\n{"rt":1,"key":"k","payload":""}\n',
     "format 'something-else'"),
    (b'{"format":"hydrotwin-zenoh-jsonl","version":7}\n', "unsupported"),
    (b"\x89PNG\r\n\x1a\n\x00\x00", "no hydrotwin header"),
])
def test_wrong_format_under_the_suffix(tmp_path, content, words):
    p = tmp_path / "w.jsonl"
    p.write_bytes(content)
    r = JsonlRecordingReader(p)
    assert list(r) == []
    assert len(r.damage) == 1 and r.damage[0].where == f"{p}:1" and words in r.damage[0].reason


def test_plain_text_under_gz_suffix(tmp_path):
    p = tmp_path / "w.jsonl.gz"
    p.write_bytes(b'{"format":"hydrotwin-zenoh-jsonl","version":1}\n')
    r = JsonlRecordingReader(p)
    assert list(r) == [] and "@" in r.damage[0].where and "gzip" in r.damage[0].reason


def test_missing_file_is_user_error(tmp_path):
    with pytest.raises(UserError, match="not found"):
        list(JsonlRecordingReader(tmp_path / "none.jsonl"))


def test_damage_error_is_one_line_exit_3(tmp_path):
    p = tmp_path / "e.jsonl"
    p.write_bytes(b"junk\n")
    r = JsonlRecordingReader(p)
    list(r)
    err = damage_error(r.damage)
    assert isinstance(err, DamagedInput) and err.exit_code == 3
    assert str(p) in str(err) and "\n" not in str(err)


def test_overlong_line_skipped(tmp_path):
    p = _write(tmp_path, "l.jsonl", 3)
    lines = p.read_bytes().split(b"\n")
    lines.insert(2, b"x" * 5000)
    p.write_bytes(b"\n".join(lines))
    r = JsonlRecordingReader(p, max_line_bytes=1000)
    assert list(r) == records(3, extras=False)
    assert [d.where for d in r.damage] == [f"{p}:3"] and "longer" in r.damage[0].reason


WRITER = textwrap.dedent("""
    import sys, time
    from hydrotwin.adapters.zenoh.jsonl_recording import JsonlRecordingWriter
    from hydrotwin.adapters.recording_base import ZenohRecord
    w = JsonlRecordingWriter(sys.argv[1])
    i = 0
    print("ready", flush=True)
    while True:
        w.write(ZenohRecord(time.time(), "hydraulics/m1/boom/telemetry",
                            b'{"seq":%d,"t":%f}' % (i, i * 0.005)))
        i += 1
        time.sleep(0.005)
""")


@pytest.mark.parametrize("suffix", [".jsonl", ".jsonl.gz"])
def test_kill_9_loses_at_most_the_last_second(tmp_path, suffix):
    path = tmp_path / f"k{suffix}"
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(path)], stdout=subprocess.PIPE,
                            text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        time.sleep(2.5)
        t_kill = time.time()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    r = JsonlRecordingReader(path)
    got = list(r)
    assert len(got) > 50
    assert [json.loads(g.payload)["seq"] for g in got] == list(range(len(got)))
    assert got[-1].rt >= t_kill - 1.0, f"lost {t_kill - got[-1].rt:.3f} s"
    # damage, if any, is only at the very end (a truncated stream or last line)
    for d in r.damage:
        assert "truncated" in d.reason
