"""The README's own examples, taken from README.md by this test and run as written.

- Quickstart: each ``pip install ... && COMMAND`` line; ``hydrotwin demo`` runs (shortened with
  its ``--duration`` option: the seal still fails at 60 s) and does what the README says.
- Configuration: the TOML block is accepted by every command that takes ``--config``, and the
  same file with one unknown section is refused by each of them in one line.
- The CLI reference's figures that the code can check (simulate's column count, benchmark
  names, the config section list).
"""

from __future__ import annotations

import argparse
import json
import re
import shlex
import subprocess
import sys
import tomllib
from datetime import datetime, timezone
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")
HYDROTWIN = [sys.executable, "-m", "hydrotwin"]


def section(title: str) -> str:
    """The text of the README section headed ``title`` (up to the next heading of its level)."""
    m = re.search(rf"^(#+) {re.escape(title)}\s*$", README, re.M)
    assert m, f"README has no section {title!r}"
    level = len(m.group(1))
    rest = README[m.end():]
    end = re.search(rf"^#{{1,{level}}} ", rest, re.M)
    return rest[: end.start()] if end else rest


def code_blocks(text: str, lang: str) -> list[str]:
    return re.findall(rf"```{lang}\n(.*?)```", text, re.S)


def quickstart_commands() -> list[tuple[str, list[str]]]:
    """(install part, command argv) of each Quickstart line ``pip install X && CMD  # ...``."""
    (block,) = code_blocks(section("Quickstart"), "sh")
    out = []
    for line in block.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        install, _, cmd = line.partition("&&")
        out.append((install.strip(), shlex.split(cmd)))
    return out


def config_example() -> str:
    (block,) = code_blocks(section("Configuration"), "toml")
    return block


def run(argv, cwd, timeout=180):
    return subprocess.run(HYDROTWIN + [str(a) for a in argv], cwd=cwd, capture_output=True,
                          text=True, timeout=timeout)


# ------------------------------------------------------------------ quickstart

def test_quickstart_installs_name_extras_that_exist():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    extras = project["optional-dependencies"]
    lines = quickstart_commands()
    assert [cmd[0] for _, cmd in lines] == ["hydrotwin", "pytest"]
    for install, _ in lines:
        words = shlex.split(install)
        assert words[:3] == ["pip", "install", "-e"], install
        spec = words[3]
        extra = re.fullmatch(r"\.(?:\[(\w+)\])?", spec)
        assert extra, spec
        if extra.group(1):
            assert extra.group(1) in extras, f"{spec}: no such extra"
    assert "hydrotwin" in project["scripts"]
    assert any("asammdf" in d for d in extras["mf4"]) and "hydrotwin[mf4]" in extras["test"]


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """The Quickstart's ``hydrotwin demo``, in a fresh folder, shortened to 70 s of data."""
    (_, cmd), = [c for c in quickstart_commands() if c[1][0] == "hydrotwin"]
    assert cmd == ["hydrotwin", "demo"]
    cwd = tmp_path_factory.mktemp("quickstart")
    r = run(cmd[1:] + ["--duration", "70"], cwd)
    assert r.returncode == 0, r.stderr
    return cwd, r


def test_quickstart_demo_writes_what_the_readme_says(demo):
    cwd, r = demo
    out = cwd / "hydrotwin-demo"
    for name in ("twin.rrd", "events.jsonl", "telemetry.log", "summary.json"):
        assert (out / name).stat().st_size > 0, name
    # "says how to open the dashboard" exactly as the README quotes it
    assert "rerun hydrotwin-demo/twin.rrd" in r.stdout
    assert "rerun --serve-web --bind 127.0.0.1 --web-viewer-port 9090 hydrotwin-demo/twin.rrd" in r.stdout


def test_quickstart_demo_finds_the_seal_failure_after_60_s_with_its_times(demo):
    """"seal failure at 60 s": one leakage alarm after 60 s, counted apart from the warning, and
    printed with its time since the start and in UTC (computed here from the event's epoch t)."""
    cwd, r = demo
    out = cwd / "hydrotwin-demo"
    s = json.loads((out / "summary.json").read_text())
    a = s["actuators"]["node1"]
    assert a["alarms"] == {"leakage": 1}
    assert a["warnings"].get("leakage") == 1 and "leakage" not in a.get("notes", {})
    events = [json.loads(ln) for ln in (out / "events.jsonl").read_text().splitlines()]
    alarm = next(e for e in events if e["kind"] == "leakage" and e["severity"] == "alarm"
                 and e["state"] == "raised")
    assert alarm["t"] > 1e9  # events keep the epoch t
    rel = alarm["t"] - s["t_start"]
    assert 60.0 < rel < 70.0
    raised = next(x for x in a["raised"] if x["severity"] == "alarm")
    assert raised["t"] == alarm["t"] and abs(raised["t_rel_s"] - rel) < 1e-3
    utc = datetime.fromtimestamp(alarm["t"], tz=timezone.utc).strftime("%Y-%m-%d %H:%M:%S")
    line = next(ln for ln in r.stdout.splitlines() if "alarm leakage at" in ln)
    assert f"+{rel:.2f} s" in line and utc in line and line.rstrip().endswith("UTC)"), line
    assert "leakage 1; leakage 1" in r.stdout  # the table: alarms; warnings


def test_quickstart_demo_again_is_refused_until_overwrite(demo, tmp_path):
    cwd, _ = demo
    r = run(["demo", "--duration", "1"], cwd)
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "exists" in r.stderr and "--overwrite" in r.stderr
    before = (cwd / "hydrotwin-demo" / "summary.json").read_text()
    assert json.loads(before)["samples"] == 70_000  # untouched by the refused run


# ------------------------------------------------------------------ configuration example

@pytest.fixture(scope="module")
def rec(tmp_path_factory):
    """A short bench recording to replay and calibrate with the README's config."""
    d = tmp_path_factory.mktemp("cfgrec")
    p = d / "rec.log"
    r = run(["bench", "--to", p, "--fast", "--duration", "3", "--start-time", "1.8e9"], d)
    assert r.returncode == 0, r.stderr
    return p


def config_commands(cfg: Path, rec: Path, d: Path) -> dict[str, list]:
    """Every command that takes --config, with the rest of what it needs to run briefly."""
    return {
        "report": ["report", "--config", cfg],
        "simulate": ["simulate", "--duration", "0.2", "--out", d / "s.csv", "--config", cfg],
        "bench": ["bench", "--to", d / "b.log", "--fast", "--duration", "0.5", "--config", cfg],
        "replay": ["replay", rec, "--fast", "--quiet", "--config", cfg],
        "serve": ["serve", "--from", "can:virtual:readme-cfg", "--duration", "0.3", "--quiet",
                  "--config", cfg],
        "demo": ["demo", "--duration", "0.5", "--out", d / "demo", "--config", cfg],
        "calibrate": ["calibrate", rec, "--out", d / "env.toml", "--config", cfg],
        "whatif": ["whatif", rec, "--json", "--config", cfg],
        "record": ["record", "--from", "can:virtual:readme-rec", "--out", d / "r.log", "--duration", "0.2",
                   "--config", cfg],
        "play": ["play", rec, "--to", "can:virtual:readme-play", "--fast", "--config", cfg],
    }


def test_every_config_command_is_listed():
    """The commands tested below are all the commands with a --config option."""
    from hydrotwin.adapters.cli.main import COMMANDS, build_parser

    with_config = []
    for name in COMMANDS:
        p = build_parser(name)
        sub = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction)).choices[name]
        if any("--config" in a.option_strings for a in sub._actions):
            with_config.append(name)
    assert set(with_config) <= set(config_commands(Path("c"), Path("r"), Path("d"))), with_config


def in_process(argv, capsys) -> tuple[int, str]:
    """A command run in this process (start-up is most of a short command's time)."""
    from hydrotwin.adapters.cli.main import main

    capsys.readouterr()
    rc = main([str(a) for a in argv])
    return rc, capsys.readouterr().err


def test_readme_config_example_is_accepted_by_every_command(rec, tmp_path, capsys):
    cfg = tmp_path / "readme.toml"
    cfg.write_text(config_example(), encoding="utf-8")
    from hydrotwin.adapters.config_files import load_config

    params, tc = load_config(cfg)
    assert abs(params.cylinder.bore_m - 0.060) < 1e-12 and abs(params.relief.crack_pa - 180e5) < 1e-3
    assert tc.envelope.eff_tol == 0.03 and tc.baseline_learn_s == 30
    for name, argv in config_commands(cfg, rec, tmp_path).items():
        rc, err = in_process(argv, capsys)
        # calibrate may find a 3 s bench too short to fit; what it must not do is refuse the file
        assert rc == 0 or (name == "calibrate" and rc == 2 and str(cfg) not in err), f"{name}: {err}"
        assert "unknown section" not in err and "Traceback" not in err, f"{name}: {err}"


def test_a_section_no_command_knows_is_one_line_for_every_command(rec, tmp_path, capsys):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(config_example() + "\n[hydraulix]\nbore_mm = 60\n", encoding="utf-8")
    for name, argv in config_commands(cfg, rec, tmp_path).items():
        rc, err = in_process(argv, capsys)
        assert rc == 2, f"{name}: {err}"
        assert err.count("\n") == 1 and "[hydraulix]: unknown section" in err, f"{name}: {err}"
        assert str(cfg) in err
        assert not (tmp_path / "s.csv").exists() and not (tmp_path / "b.log").exists()


def test_the_uci_rig_config_serves_every_command_too(tmp_path, capsys):
    """configs/uci-rig.toml ([twin], [verdicts], ...) was refused by report."""
    cfg = ROOT / "configs" / "uci-rig.toml"
    assert in_process(["report", "--config", cfg], capsys)[0] == 0
    rc, err = in_process(["simulate", "--duration", "0.1", "--out", tmp_path / "x.csv",
                          "--config", cfg], capsys)
    assert rc == 0, err


def test_readme_section_list_is_the_registry():
    from hydrotwin.twin.config import SECTIONS, circuit_sections

    text = section("Configuration")
    listed = re.search(r"Sections: (.*?)\n\n", text, re.S).group(1)
    names = re.findall(r"`([a-z_,\s]+)`", listed)
    words = {w.strip() for group in names for w in group.split(",") if w.strip()}
    assert words == set(circuit_sections()) | set(SECTIONS)


# ------------------------------------------------------------------ CLI reference figures

def test_simulate_column_count_matches_the_readme(tmp_path):
    row = next(ln for ln in section("CLI reference").splitlines() if ln.startswith("| `simulate"))
    n = int(re.search(r"\((\d+) columns", row).group(1))
    out = tmp_path / "s.csv"
    r = run(["simulate", "--duration", "0.01", "--out", out], tmp_path)
    assert r.returncode == 0, r.stderr
    header = out.read_text().splitlines()[0].split(",")
    assert len(header) == n == 39


def test_benchmark_names_in_readme_and_help():
    from hydrotwin.adapters.cli.commands import benchmark_cmd

    row = next(ln for ln in section("CLI reference").splitlines() if ln.startswith("| `benchmark"))
    for name in benchmark_cmd.NAMES + ("all", "accuracy"):
        assert name in row, name
    assert "accuracy" in benchmark_cmd.HELP
    r = subprocess.run(HYDROTWIN + ["--help"], capture_output=True, text=True, timeout=120)
    assert "accuracy" in r.stdout
