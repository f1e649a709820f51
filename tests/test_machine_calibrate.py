"""``calibrate --config machine.toml``: the ``[can]`` section is copied into the written config
with its ``dbc`` path resolving from the written file's place, so the output loads (and
replays) wherever it is written."""

from __future__ import annotations

import json
import shutil
import tomllib
from pathlib import Path

import pytest

from hydrotwin.adapters.can.machine import load_machine
from hydrotwin.adapters.cli.main import main

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "configs" / "example-j1939.toml"


@pytest.fixture(scope="module")
def healthy(tmp_path_factory):
    """Two healthy recordings in the example layout: payload steps (pressure spread) and a
    cold start (temperature spread), what the map's fit needs."""
    d = tmp_path_factory.mktemp("rec")
    out = []
    for i, scen in enumerate(("payload", "warm-up")):
        p = d / f"{scen}.log"
        assert main(["bench", "--config", str(EXAMPLE), "--scenario", scen, "--duration", "120",
                     "--fast", "--start-time", str(1000 * i), "--seed", "3", "--to", str(p)]) == 0
        out.append(str(p))
    return out


def test_calibrated_config_written_elsewhere_finds_its_dbc(tmp_path, healthy, capsys):
    mdir = tmp_path / "machine"
    mdir.mkdir()
    for f in ("example-j1939.toml", "example-j1939.dbc"):
        shutil.copy(ROOT / "configs" / f, mdir / f)
    out = tmp_path / "site" / "calibrated" / "env.toml"
    out.parent.mkdir(parents=True)
    assert main(["calibrate", *healthy, "--config", str(mdir / "example-j1939.toml"),
                 "--out", str(out)]) == 0
    doc = tomllib.loads(out.read_text())
    assert doc["can"]["dbc"] == "../../machine/example-j1939.dbc"  # relative: they share tmp_path
    m = load_machine(out)
    assert m.dbc_path.resolve() == (mdir / "example-j1939.dbc").resolve()
    assert m.db.get_message_by_name("EHYD1").frame_id == load_machine(EXAMPLE).db.get_message_by_name(
        "EHYD1").frame_id
    assert doc["can"]["signals"] == tomllib.loads(EXAMPLE.read_text())["can"]["signals"]
    # and the written config replays the machine's recording from there
    summ = tmp_path / "s.json"
    assert main(["replay", healthy[0], "--fast", "--quiet", "--config", str(out),
                 "--summary", str(summ)]) == 0
    s = json.loads(summ.read_text())
    assert s["samples"] == 12000 and "excavator-7/boom" in s["actuators"]


def test_calibrated_config_far_from_its_dbc_gets_an_absolute_path(tmp_path, healthy, capsys):
    out = tmp_path / "env.toml"
    assert main(["calibrate", *healthy, "--config", str(EXAMPLE), "--out", str(out)]) == 0
    dbc = tomllib.loads(out.read_text())["can"]["dbc"]
    target = (ROOT / "configs" / "example-j1939.dbc").resolve()
    # absolute unless the two share a directory below the root
    assert Path(dbc).is_absolute() == (Path(*target.parts[:2]) != Path(*out.resolve().parts[:2]))
    assert load_machine(out).dbc_path.resolve() == target


def test_calibrate_keeps_an_absolute_dbc_pointing_at_the_same_file(tmp_path, healthy, capsys):
    cfg = tmp_path / "abs.toml"
    target = (ROOT / "configs" / "example-j1939.dbc").resolve()
    cfg.write_text(EXAMPLE.read_text().replace('dbc = "example-j1939.dbc"', f'dbc = "{target.as_posix()}"'))
    out = tmp_path / "deeper" / "env.toml"
    out.parent.mkdir()
    assert main(["calibrate", *healthy, "--config", str(cfg), "--out", str(out)]) == 0
    assert load_machine(out).dbc_path.resolve() == target
