"""Scenarios by name (shipped with the package) or by path (a TOML file of the user's)."""

from __future__ import annotations

from pathlib import Path

from twin.scenario import Scenario, parse_scenario
from twin.scenarios import load_builtin, names

from .config_files import read_text
from .errors import UserError


def load_scenario(arg: str) -> Scenario:
    """A built-in scenario by name, or a scenario TOML file by path."""
    if arg in names():
        return load_builtin(arg)
    path = Path(arg)
    if arg.endswith(".toml") or path.exists():
        return parse_scenario(read_text(path, "scenario file"), str(path), name=path.stem)
    raise UserError(f"unknown scenario '{arg}' (known: {', '.join(names())}; or give a .toml path)")
