"""The CLI loads only the command it runs (start-up), and every command stands alone."""

import subprocess
import sys

import pytest

from hydrotwin.adapters.cli.main import COMMANDS

PROBE = """
import contextlib, io, sys
from hydrotwin.adapters.cli.main import main
with contextlib.redirect_stdout(io.StringIO()):
    rc = main(sys.argv[1:])
heavy = [m for m in ("can", "rerun", "zenoh", "scipy.optimize", "cantools") if m in sys.modules]
print(rc, ",".join(heavy))
"""


def _probe(*argv: str) -> tuple[int, list[str]]:
    out = subprocess.run([sys.executable, "-c", PROBE, *argv], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    rc, heavy = out.stdout.split("\n")[0].split(" ")
    return int(rc), [h for h in heavy.split(",") if h]


def test_report_loads_no_bus_no_dashboard_no_solver():
    assert _probe("report") == (0, [])


def test_a_log_replay_loads_neither_python_can_nor_cantools(tmp_path):
    """A .log replay reads frame arrays and the DBC's kept parse: python-can (and with it its MF4
    support's asammdf and pandas' import) and cantools stay unloaded. The same frames as .asc,
    read as can.Messages, load python-can: the probe sees it."""
    import gzip
    from pathlib import Path

    from hydrotwin.adapters.can.recordings import CanRecordingWriter, open_reader

    rec = Path(__file__).resolve().parents[1] / "recordings" / "nominal.log.gz"
    log = tmp_path / "nominal.log"
    log.write_bytes(gzip.decompress(rec.read_bytes())[:200_000].rsplit(b"\n", 1)[0] + b"\n")

    def outputs(stem: str) -> list[str]:
        return ["--fast", "--quiet", "--events", str(tmp_path / f"{stem}.jsonl"),
                "--summary", str(tmp_path / f"{stem}.json"), "--rrd", str(tmp_path / f"{stem}.rrd")]

    rc, heavy = _probe("replay", str(log), *outputs("log"))
    assert rc == 0 and "rerun" in heavy and "can" not in heavy and "cantools" not in heavy, heavy
    asc = tmp_path / "nominal.asc"
    with CanRecordingWriter(asc) as w:
        for msg in open_reader(log):
            w.write(msg)
    rc, heavy = _probe("replay", str(asc), *outputs("asc"))
    assert rc == 0 and "can" in heavy, heavy
    assert (tmp_path / "asc.json").read_text().count("actuator") == (tmp_path / "log.json").read_text().count("actuator")


@pytest.mark.parametrize("name", COMMANDS)
def test_each_command_parses_alone(name):
    # a fresh interpreter with only this command's module: its help must build on its own
    out = subprocess.run([sys.executable, "-m", "hydrotwin", name, "--help"], capture_output=True,
                         text=True, timeout=120)
    assert out.returncode == 0 and f"usage: hydrotwin {name}" in out.stdout, out.stderr


def test_no_command_or_an_unknown_one_gets_the_whole_usage():
    for argv in ([], ["nosuch"]):
        out = subprocess.run([sys.executable, "-m", "hydrotwin", *argv], capture_output=True,
                             text=True, timeout=120)
        assert out.returncode == 2 and "COMMAND" in out.stderr
        assert "invalid choice" in out.stderr or "required" in out.stderr


def test_every_option_of_every_command_has_help():
    """A newcomer reads --help: no option is listed without a word on what it does."""
    import argparse

    from hydrotwin.adapters.cli.main import build_parser

    bare = []

    def walk(parser, name):
        for a in parser._actions:
            if isinstance(a, argparse._SubParsersAction):
                for sub_name, sub in a.choices.items():
                    walk(sub, f"{name} {sub_name}")
            elif a.option_strings and a.help is None:
                bare.append(f"{name} {a.option_strings[-1]}")

    for name in COMMANDS:
        walk(build_parser(name), "hydrotwin")
    assert bare == [], bare


def test_version_is_answered_without_loading_the_commands():
    rc_out = subprocess.run([sys.executable, "-c", "import sys\nfrom hydrotwin.adapters.cli.main import main\n"
                             "rc = main(['--version'])\nprint(rc, 'hydrotwin.adapters.cli.commands.serve_cmd' in sys.modules)"],
                            capture_output=True, text=True, timeout=120)
    lines = rc_out.stdout.split("\n")
    assert lines[0].startswith("hydrotwin ") and lines[1] == "0 False", rc_out.stdout + rc_out.stderr
