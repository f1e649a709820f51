"""The house: one top-level name, the monitor apart from the plant, both installs working."""

from __future__ import annotations

import ast
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
MONITOR = sorted(p for p in (REPO / "twin").glob("*.py"))


def _imports(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
            names |= {f"{node.module}.{a.name}" for a in node.names}
    return names


@pytest.mark.parametrize("path", MONITOR, ids=lambda p: p.name)
def test_monitor_module_never_imports_the_plant_or_an_adapter(path):
    bad = {n for n in _imports(path)
           if n.startswith(("hydrotwin.twin.plant", "hydrotwin.adapters")) or n.split(".")[0] in
           ("twin", "adapters", "can", "zenoh", "rerun", "cantools")}
    assert not bad, f"{path.name} imports {sorted(bad)}"


def test_importing_the_whole_monitor_loads_no_plant_module():
    code = ("import importlib, pkgutil, sys\n"
            "import hydrotwin.twin as t\n"
            "for m in pkgutil.iter_modules(t.__path__):\n"
            "    if m.name != 'plant': importlib.import_module('hydrotwin.twin.' + m.name)\n"
            "import hydrotwin.adapters.runtime.pipeline, hydrotwin.adapters.runtime.decode\n"
            "print(sorted(n for n in sys.modules if n.startswith('hydrotwin.twin.plant')))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd="/")
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"


def test_plant_is_pure_no_file_or_network_io():
    for path in sorted((REPO / "twin").rglob("*.py")):
        text = path.read_text(encoding="utf-8")
        for word in ("open(", "read_text(", "importlib.resources", "socket", "subprocess"):
            assert word not in text, f"{path.relative_to(REPO)} has {word}"


def test_python_dash_m_hydrotwin():
    r = subprocess.run([sys.executable, "-m", "hydrotwin", "--help"], capture_output=True,
                       text=True, cwd="/")
    assert r.returncode == 0 and r.stdout.startswith("usage: hydrotwin"), r.stderr


def test_editable_install_maps_the_source_folders():
    code = ("import hydrotwin, hydrotwin.twin.physics as p, hydrotwin.adapters.can.layout as l;"
            "print(hydrotwin.__file__); print(p.__file__); print(l.DBC_PATH)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd="/")
    assert r.returncode == 0, r.stderr
    init, physics, dbc = r.stdout.split("\n")[:3]
    assert Path(physics).parent.name == "twin" and Path(dbc).is_file()


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    # built from a copy: setuptools builds in the source tree's build/, and under pytest-xdist
    # another worker may be building the same wheel there at the same time
    src = tmp_path_factory.mktemp("src") / "hydrotwin"
    shutil.copytree(REPO, src, ignore=shutil.ignore_patterns(
        ".git", ".venv*", "build", "*.egg-info", "__pycache__", ".pytest_cache"))
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                        "-v", "-w", str(out), str(src)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    # a data folder setuptools keeps only for now, with a warning, is a package of its own
    assert "is absent from the `packages` configuration" not in r.stdout + r.stderr, r.stdout[-3000:]
    (whl,) = out.glob("hydrotwin-*.whl")
    return whl


def test_wheel_holds_one_top_level_name(wheel):
    with zipfile.ZipFile(wheel) as z:
        names = z.namelist()
    tops = {n.split("/")[0] for n in names}
    assert {t for t in tops if not t.endswith(".dist-info")} == {"hydrotwin"}
    for must in ("hydrotwin/__main__.py", "hydrotwin/twin/estimator.py",
                 "hydrotwin/twin/plant/scenarios/nominal.toml", "hydrotwin/adapters/can/hydrotwin.dbc",
                 "hydrotwin/adapters/can/hydrotwin.dbc.json",
                 "hydrotwin/adapters/cli/commands/serve_cmd.py"):
        assert must in names, must
    assert not any(n.startswith(("hydrotwin/tests/", "hydrotwin/benchmarks/")) for n in names)


def test_regular_install_runs(wheel, tmp_path):
    target = tmp_path / "site"
    r = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target",
                        str(target), str(wheel)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    code = ("import sys; sys.path.insert(0, sys.argv[1]);"
            "import hydrotwin; assert hydrotwin.__file__.startswith(sys.argv[1]), hydrotwin.__file__;"
            "from hydrotwin.adapters.cli.main import main;"
            "sys.exit(main(['simulate', '--scenario', 'nominal', '--duration', '0.05', '--out', sys.argv[2]]))")
    r = subprocess.run([sys.executable, "-c", code, str(target), str(tmp_path / "sim.csv")],
                       capture_output=True, text=True, cwd=str(tmp_path))
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "sim.csv").read_text().count("\n") > 10
