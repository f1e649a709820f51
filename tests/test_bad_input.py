"""Damaged recordings of every format and invalid config files through the real CLI.

Recordings (.log, .log.gz, .asc, .blf, .mf4, .jsonl, .jsonl.gz): truncated in the middle of a
record, a garbage line, binary noise. ``hydrotwin replay FILE --fast --summary S`` reads up to
the damage, names it (``file:line`` or ``file@byte``) in ONE stderr line without a traceback,
processes the rest and exits 3; the summary holds the samples before the damage and, where the
format lets reading go on (text lines), after it too. A wrong file (empty, a PNG or CSV, another
format under a known suffix) is no recording at all: one line saying what it is not, exit 2.

Config files: every invalid key, unit or value of ``--config`` is one line naming the key
(the parser for the many, the CLI for a few), exit 2, no traceback.
"""

from __future__ import annotations

import gzip
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from hydrotwin.adapters.can.recordings import CanRecordingWriter, LogFileReader, read_log_arrays
from hydrotwin.adapters.cli.main import main
from hydrotwin.adapters.zenoh.jsonl_recording import JsonlRecordingWriter
from hydrotwin.twin.config import config_from_toml
from hydrotwin.twin.params import ConfigError

import frame_fuzz as ff

ROOT = Path(__file__).resolve().parents[1]
FRAMES = ff.bench_frames(0.4, node=1, seed=3)  # 840 frames, 400 samples
CAN_FMTS = ("log", "log.gz", "asc", "blf", "mf4")
ALL_FMTS = CAN_FMTS + ("jsonl", "jsonl.gz")
WHERE = re.compile(r"(:\d+|@\d+)")


def _jsonl_records():
    from hydrotwin.adapters.can.assembler import SampleAssembler
    from hydrotwin.adapters.zenoh.telemetry import encode_samples

    samples = list(SampleAssembler(1).feed_all(FRAMES))
    return [(1000.0 + s.t_s, "hydraulics/m1/boom/telemetry", encode_samples(s)) for s in samples]


def write_clean(path: Path) -> Path:
    fmt = path.name.split(".", 1)[1]
    if fmt.startswith("jsonl"):
        with JsonlRecordingWriter(path) as w:
            for rt, key, payload in _jsonl_records():
                w.write_raw(rt, key, payload)
    else:
        with CanRecordingWriter(path) as w:
            for m in FRAMES:
                w.write(m)
    return path


def replay(path: Path, tmp_path: Path, capsys) -> tuple[int, str, dict | None]:
    summary = tmp_path / "summary.json"
    summary.unlink(missing_ok=True)
    rc = main(["replay", str(path), "--fast", "--quiet", "--summary", str(summary)])
    err = capsys.readouterr().err
    doc = json.loads(summary.read_text()) if summary.exists() else None
    return rc, err, doc


def _one_damage_line(err: str, path: Path) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    line = lines[0]
    assert line.startswith("hydrotwin replay: error:") and path.name in line, line
    assert WHERE.search(line.split(path.name, 1)[1]), f"no line or byte offset in: {line}"
    return line


@pytest.fixture(scope="module")
def clean(tmp_path_factory) -> dict[str, tuple[Path, dict]]:
    """A clean recording of each format and its replay summary (exit 0)."""
    d = tmp_path_factory.mktemp("clean")
    out = {}
    for fmt in ALL_FMTS:
        p = write_clean(d / f"rec.{fmt}")
        s = d / f"{fmt}.json"
        assert main(["replay", str(p), "--fast", "--quiet", "--summary", str(s)]) == 0
        out[fmt] = (p, json.loads(s.read_text()))
        assert out[fmt][1]["samples"] >= 390
    return out


def _text(path: Path) -> bytes:
    raw = path.read_bytes()
    return gzip.decompress(raw) if path.name.endswith(".gz") else raw


def _put(path: Path, text: bytes) -> None:
    path.write_bytes(gzip.compress(text) if path.name.endswith(".gz") else text)


TEXT_FMTS = ("log", "log.gz", "asc", "jsonl", "jsonl.gz")


@pytest.mark.parametrize("fmt", TEXT_FMTS)
@pytest.mark.parametrize("junk", [b"this is not a record", b"\x00\xff\xfe binary \x80\x81 noise",
                                  b"(12.5) can0 1G1#zz", b'{"rt": 1, "key": 5}'])
def test_garbage_line_in_the_middle_is_skipped(fmt, junk, clean, tmp_path, capsys):
    src, want = clean[fmt]
    lines = _text(src).split(b"\n")
    mid = len(lines) // 2
    p = tmp_path / f"bad.{fmt}"
    _put(p, b"\n".join(lines[:mid] + [junk] + lines[mid:]))
    rc, err, doc = replay(p, tmp_path, capsys)
    assert rc == 3
    line = _one_damage_line(err, p)
    assert f":{mid + 1}" in line  # the inserted line's number
    # the samples on both sides of the damage were processed
    assert doc["samples"] == want["samples"] and doc["frames"] == want["frames"]
    assert doc["damage"] and doc["damage"][0].split(": ")[0].endswith(f":{mid + 1}")


@pytest.mark.parametrize("fmt", ALL_FMTS)
def test_truncated_in_the_middle_of_a_record(fmt, clean, tmp_path, capsys):
    src, want = clean[fmt]
    raw = src.read_bytes()
    p = tmp_path / f"cut.{fmt}"
    if fmt in TEXT_FMTS and not fmt.endswith(".gz"):
        cut = raw.index(b"\n", len(raw) // 2) - 5  # inside a record line
    else:
        cut = len(raw) // 2
    p.write_bytes(raw[:cut])
    rc, err, doc = replay(p, tmp_path, capsys)
    assert rc == 3
    _one_damage_line(err, p)
    if fmt == "mf4":  # not a stream: nothing is readable from a cut MF4 file
        assert doc["samples"] == 0
    else:  # the samples before the damage
        assert 0.2 * want["samples"] < doc["samples"] < want["samples"]


@pytest.mark.parametrize("fmt", ("log.gz", "blf", "mf4", "jsonl.gz"))
def test_binary_noise_in_the_middle(fmt, clean, tmp_path, capsys):
    src, want = clean[fmt]
    raw = bytearray(src.read_bytes())
    mid = len(raw) // 2
    raw[mid:mid + 64] = bytes((i * 37 + 11) % 256 for i in range(64))
    p = tmp_path / f"noise.{fmt}"
    p.write_bytes(bytes(raw))
    rc, err, doc = replay(p, tmp_path, capsys)
    if rc == 0:  # noise inside a zlib stream always breaks it; MF4/BLF data may decode as data
        assert fmt in ("mf4", "blf") and doc["samples"] > 0
        return
    assert rc == 3
    _one_damage_line(err, p)
    assert doc["samples"] <= want["samples"]


def _one_wrong_file_line(err: str, path: Path, says: str) -> str:
    """A wrong file (not damaged): one line naming the file and what it is not, exit 2."""
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    line = lines[0]
    assert line.startswith("hydrotwin replay: error:") and path.name in line and says in line, line
    assert "damaged" not in line and "processed" not in line, line
    return line


@pytest.mark.parametrize("fmt", ALL_FMTS)
def test_empty_file(fmt, tmp_path, capsys):
    """An empty file is a wrong file, not a damaged recording: exit 2, "empty file", no table."""
    p = tmp_path / f"empty.{fmt}"
    p.write_bytes(b"")
    rc, err, doc = replay(p, tmp_path, capsys)
    assert rc == 2 and doc is None
    _one_wrong_file_line(err, p, "empty file")


@pytest.mark.parametrize("fmt", ("log.gz", "jsonl.gz"))
def test_gzip_of_nothing_is_an_empty_file(fmt, tmp_path, capsys):
    p = tmp_path / f"empty.{fmt}"
    p.write_bytes(gzip.compress(b""))
    rc, err, doc = replay(p, tmp_path, capsys)
    assert rc == 2 and doc is None
    _one_wrong_file_line(err, p, "empty file")


PNG = b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR" + bytes(40)
CSV = b"t_s,x_m,v_m_per_s\n0,0.1,0\n0.001,0.1,0\n"
NOT_A = {"log": "not a candump log (line 1: ", "asc": "not a Vector ASC log (line 1: ",
         "blf": "not a Vector BLF file", "mf4": "not an ASAM MF4 file",
         "jsonl": "not a hydrotwin Zenoh recording (line 1: ",
         "log.gz": "not a gzip file", "jsonl.gz": "not a gzip file"}


@pytest.mark.parametrize("what", ("png", "csv"))
@pytest.mark.parametrize("fmt", ALL_FMTS)
def test_png_or_csv_under_a_recording_suffix(fmt, what, tmp_path, capsys):
    p = tmp_path / f"{what}.{fmt}"
    p.write_bytes(PNG if what == "png" else CSV)
    rc, err, doc = replay(p, tmp_path, capsys)
    assert rc == 2 and doc is None
    line = _one_wrong_file_line(err, p, NOT_A[fmt])
    if what == "csv" and "line 1" in line:
        assert "'t_s,x_m,v_m_per_s'" in line, line  # what line 1 holds, shown


@pytest.mark.parametrize("what", ("png", "csv"))
@pytest.mark.parametrize("fmt", ("log.gz", "jsonl.gz"))
def test_png_or_csv_gzipped_under_a_gz_suffix(fmt, what, tmp_path, capsys):
    p = tmp_path / f"{what}.{fmt}"
    p.write_bytes(gzip.compress(PNG if what == "png" else CSV))
    rc, err, doc = replay(p, tmp_path, capsys)
    assert rc == 2 and doc is None
    _one_wrong_file_line(err, p, NOT_A[fmt.removesuffix(".gz")])


@pytest.mark.parametrize("ctrl", [0x1E, 0x1C, 0x0B, 0x0C, 0x85])
def test_a_control_byte_in_line_1_stays_one_escaped_line(ctrl, tmp_path, capsys):
    """A gzip file under ``.log`` whose header (its mtime) holds a byte that is a line break to
    str.splitlines or a terminal (0x1c-0x1e, VT, FF; NEL as 0x85): the error quotes line 1
    with every control byte escaped, one line. (The header's mtime made this depend on when
    the file was written: 0x1e once broke the line in two.)"""
    p = tmp_path / "wrong.log"
    p.write_bytes(b"\x1f\x8b\x08\x08T" + bytes([ctrl]) + b"*k\x02\xffrec.log\x00t\x9d;")
    rc, err, doc = replay(p, tmp_path, capsys)
    assert rc == 2 and doc is None
    line = _one_wrong_file_line(err, p, NOT_A["log"])
    assert f"\\x{ctrl:02x}" in line and line.isprintable(), line


def test_play_refuses_a_wrong_file_before_opening_the_bus(tmp_path):
    p = tmp_path / "x.log"
    p.write_bytes(CSV)
    r = subprocess.run([sys.executable, "-m", "hydrotwin", "play", str(p), "--to", "can:virtual:wf",
                        "--fast"], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "not a candump log (line 1: 't_s,x_m,v_m_per_s')" in r.stderr


def test_damage_after_valid_content_stays_exit_3(clean, tmp_path, capsys):
    """A recording that starts right and breaks later is damaged: the rest is processed, exit 3."""
    src, want = clean["log"]
    lines = src.read_bytes().split(b"\n")
    p = tmp_path / "late.log"
    p.write_bytes(b"\n".join(lines[:300]) + b"\n" + CSV)
    rc, err, doc = replay(p, tmp_path, capsys)
    assert rc == 3 and "damaged" in err and "the rest was processed" in err
    _one_damage_line(err, p)
    assert 0 < doc["samples"] <= want["samples"]


@pytest.mark.parametrize("content_fmt, suffix", [
    ("log", "blf"), ("log", "mf4"), ("log", "asc"), ("log", "jsonl"), ("blf", "log"),
    ("blf", "log.gz"), ("asc", "log"), ("jsonl", "log"), ("jsonl", "asc"), ("mf4", "jsonl"),
    ("log.gz", "jsonl.gz"), ("jsonl.gz", "log.gz"), ("blf", "jsonl.gz"), ("log.gz", "log"),
])
def test_wrong_format_under_a_known_suffix(content_fmt, suffix, clean, tmp_path, capsys):
    """Another recording format under a suffix is a wrong file: exit 2, one line, no table."""
    p = tmp_path / f"wrong.{suffix}"
    p.write_bytes(clean[content_fmt][0].read_bytes())
    rc, err, doc = replay(p, tmp_path, capsys)
    assert rc == 2 and doc is None
    gz_in_gz = suffix.endswith(".gz") and content_fmt.endswith(".gz")  # gzip right, inside wrong
    _one_wrong_file_line(err, p, NOT_A[suffix.removesuffix(".gz") if gz_in_gz else suffix])


def test_cli_subprocess_damaged_recording(clean, tmp_path):
    """The real process: exit 3, one stderr line, summary written."""
    src, want = clean["log"]
    lines = src.read_bytes().split(b"\n")
    p = tmp_path / "bad.log"
    p.write_bytes(b"\n".join(lines[:100] + [b"\xde\xad\xbe\xef"] + lines[100:]))
    s = tmp_path / "s.json"
    r = subprocess.run([sys.executable, "-m", "hydrotwin", "replay", str(p), "--fast", "--quiet",
                        "--summary", str(s)], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 3, r.stderr
    assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr and "bad.log:101" in r.stderr
    assert json.loads(s.read_text())["samples"] == want["samples"]


# ------------------------------------------------------------------ .log fast path == reader

LOG_LINES = [
    "(nan) can0 181#0000000000000000", "(inf) can0 181#0000000000000000",
    "(-1.5) can0 181#0000000000000000", "(1e3) can0 181#0000000000000000",
    "(1.0) can0 -81#0000000000000000", "(1.0) can0 +81#0000000000000000",
    "(1.0) can0 1_1#0000000000000000", "(1.0) can0 181#00_0000000000000",
    "(1.0) can0 181#0000000000000000 X", "(1.0) can0 181#00000000000000000",
    "(1.0) can0 181#", "(1.0) can0 181#R", "(1.0) can0 181#R9", "(1.0) can0 800#00",
    "(1.0) can0 00000181#0000000000000000", "(1.0) can0 181##1" + "00" * 64,
    "(1.0) can0 181##1" + "00" * 65, "(1.0) can0 20000080#0000000000000000",
    "(1.0) can0 181#00 00", "(1.) can0 181#0000000000000000", "(1.0)can0 181#00",
    "(1.0) can0 181#0000000000000000 T", "(1.0) can0 181#0000000000000000 R",
]


@pytest.mark.parametrize("line", LOG_LINES)
def test_log_fast_path_accepts_what_the_reader_accepts(line, tmp_path):
    p = tmp_path / "x.log"
    p.write_text(line + "\n", encoding="ascii")
    r = LogFileReader(p)
    msgs = list(r)
    (ids, data, dlc, ts, flags), damage = read_log_arrays(p)
    assert [str(d) for d in damage] == [str(d) for d in r.damage], line
    assert len(ids) == len(msgs)
    if msgs:
        want = ff.as_arrays(msgs)
        assert ids.tolist() == want[0].tolist() and ts.tolist() == want[3].tolist()
        assert data.tolist() == want[1].tolist() and flags.tolist() == want[4].tolist()


# ------------------------------------------------------------------ config files

BAD_CONFIGS = [
    ("[cylinder]\nbore_mm = 'wide'\n", "cylinder.bore_mm"),
    ("[cylinder]\nbore_mm = -5\n", "cylinder.bore_mm"),
    ("[cylinder]\nbore_mm = nan\n", "cylinder.bore_mm"),
    ("[cylinder]\nbore_mm = inf\n", "cylinder.bore_mm"),
    ("[cylinder]\nbore_kg = 80\n", "cylinder.bore_kg"),
    ("[cylinder]\nbore_parsec = 80\n", "cylinder.bore_parsec"),
    ("[cylinder]\nbore = 0.08\n", "cylinder.bore"),
    ("[cylinder]\ncolour = 'red'\n", "cylinder.colour"),
    ("[cylinder]\nbore_mm = true\n", "cylinder.bore_mm"),
    ("[cylinder]\nbore_mm = [80]\n", "cylinder.bore_mm"),
    ("[nonsense]\nx = 1\n", "nonsense"),
    ("cylinder = 5\n", "cylinder"),
    ("[twin]\nclock = 'sundial'\n", "twin.clock"),
    ("[twin]\nstale_s = -1\n", "twin.stale_s"),
    ("[twin]\nstale_s = 'soon'\n", "twin.stale_s"),
    ("[twin]\nstale = 1\n", "twin.stale"),
    ("[twin]\nstale_kg = 1\n", "twin.stale_kg"),
    ("[twin]\nwhatever = 1\n", "twin.whatever"),
    ("[twin]\nseq_modulus = 2.5\n", "twin.seq_modulus"),
    ("[twin]\nseq_modulus = 0\n", "twin.seq_modulus"),
    ("twin = 3\n", "twin"),
    ("[envelope]\ntemp_warn_c = 'hot'\n", "envelope.temp_warn_c"),
    ("[envelope]\ntemp_warn_kg = 50\n", "envelope.temp_warn_kg"),
    ("[envelope]\nmap_t_range_c = [30]\n", "envelope.map_t_range_c"),
    ("[envelope]\nmap_t_range_c = [30, 'x']\n", "envelope.map_t_range_c"),
    ("[envelope]\nbogus = 1\n", "envelope.bogus"),
    ("[envelope]\ntemp_warn_c = 90\ntemp_alarm_c = 80\n", "envelope"),
    ("[estimator]\nbogus = 1\n", "estimator.bogus"),
    ("[estimator]\ncircuit = 'wheel'\n", "estimator.circuit"),
    ("[estimator]\nabsent_sensors = ['p_pump', 'nose']\n", "estimator.absent_sensors"),
    ("[estimator]\nabsent_sensors = 'p_pump'\n", "estimator.absent_sensors"),
    ("[blocks]\nblock_samples = 0\n", "blocks.block_samples"),
    ("[blocks]\nblock_samples = 'many'\n", "blocks.block_samples"),
    ("[blocks]\nstuck_s = [1, 2]\n", "blocks.stuck_s"),
    ("[blocks]\nbogus_s = 1\n", "blocks.bogus_s"),
    ("[blocks\n", "invalid TOML"),
    ("[twin]\nstale_s = 1\nstale_s = 2\n", "invalid TOML"),
    ("\xff", "invalid TOML"),
]


@pytest.mark.parametrize("text, key", BAD_CONFIGS)
def test_bad_config_is_one_line_naming_the_key(text, key):
    with pytest.raises(ConfigError) as ei:
        config_from_toml(text, "cfg.toml")
    msg = str(ei.value)
    assert "\n" not in msg and msg.startswith("cfg.toml: ")
    assert key in msg, msg


def _all_twin_keys() -> list[tuple[str, str]]:
    from dataclasses import fields

    from hydrotwin.twin.blocks import BlockConfig
    from hydrotwin.twin.envelope import EnvelopeConfig
    from hydrotwin.twin.estimator import EstimatorConfig
    from hydrotwin.twin.actuator import TwinConfig
    from hydrotwin.twin.units import split_unit

    out = []
    for section, cls in (("twin", TwinConfig), ("envelope", EnvelopeConfig),
                         ("estimator", EstimatorConfig), ("blocks", BlockConfig)):
        for f in fields(cls):
            if f.name in ("block", "estimator", "envelope"):
                continue
            out.append((section, f.name if split_unit(f.name)[1] is None else f.name))
    return out


@pytest.mark.parametrize("section, key", _all_twin_keys())
@pytest.mark.parametrize("value", ["'text'", "true", "{ a = 1 }", "[[1]]", "nan", "-1e400"])
def test_every_twin_key_rejects_wrong_values(section, key, value):
    """Each key of [twin]/[envelope]/[estimator]/[blocks] with a value of the wrong kind: one
    line naming section.key."""
    with pytest.raises(ConfigError) as ei:
        config_from_toml(f"[{section}]\n{key} = {value}\n", "cfg.toml")
    msg = str(ei.value)
    assert "\n" not in msg and f"{section}.{key}" in msg, msg


def _all_param_keys() -> list[tuple[str, str]]:
    from dataclasses import fields

    from hydrotwin.twin.params import Params

    return [(s.name, f.name) for s in fields(Params) for f in fields(s.type if not isinstance(s.type, str)
                                                                      else getattr(sys.modules["hydrotwin.twin.params"], s.type))]


@pytest.mark.parametrize("section, key", _all_param_keys())
def test_every_param_key_rejects_text_and_nan(section, key):
    from hydrotwin.twin.units import split_unit

    base, unit = split_unit(key)
    for value in ("'text'", "nan", "[1, 2]"):
        with pytest.raises(ConfigError) as ei:
            config_from_toml(f"[{section}]\n{key} = {value}\n", "cfg.toml")
        assert "\n" not in str(ei.value) and f"{section}.{key}" in str(ei.value)
    if unit:  # a unit of the wrong dimension
        wrong = "kg" if unit not in ("kg",) else "m"
        with pytest.raises(ConfigError, match=rf"{section}\.{base}_{wrong}"):
            config_from_toml(f"[{section}]\n{base}_{wrong} = 1\n", "cfg.toml")


@pytest.mark.parametrize("text, key", [BAD_CONFIGS[0], BAD_CONFIGS[12], BAD_CONFIGS[35]])
def test_cli_bad_config(text, key, tmp_path, clean):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text, encoding="utf-8")
    r = subprocess.run([sys.executable, "-m", "hydrotwin", "replay", str(clean["log"][0]), "--fast",
                        "--quiet", "--config", str(cfg)], cwd=ROOT, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr
    assert key in r.stderr and "bad.toml" in r.stderr


def test_cli_config_not_utf8_or_missing(tmp_path, capsys):
    p = tmp_path / "bin.toml"
    p.write_bytes(b"\xff\xfe[twin]\n")
    rec = write_clean(tmp_path / "r.log")
    for path in (p, tmp_path / "missing.toml", tmp_path):
        rc = main(["replay", str(rec), "--fast", "--quiet", "--config", str(path)])
        err = capsys.readouterr().err
        assert rc == 2 and err.count("\n") == 1 and str(path) in err
