"""Scenarios by name (shipped as package data beside the plant) or by path (a TOML file of the user's).

The plant's scenario TOMLs live in ``hydrotwin/twin/plant/scenarios/`` as data; reading them is
I/O, so it happens here at the edge and the plant only parses text
(``hydrotwin.twin.plant.scenario.parse_scenario``). Add a scenario by dropping a TOML file there.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from hydrotwin.adapters.config_files import read_text
from hydrotwin.adapters.errors import UserError
from hydrotwin.twin.params import ConfigError
from hydrotwin.twin.plant.scenario import Scenario, parse_scenario

_DATA = ("hydrotwin.twin.plant", "scenarios")


def _folder():
    return resources.files(_DATA[0]).joinpath(_DATA[1])


def names() -> list[str]:
    """The built-in scenarios' names, sorted."""
    return sorted(p.name[:-5] for p in _folder().iterdir() if p.name.endswith(".toml"))


def builtin_text(name: str) -> str:
    if name not in names():
        raise ConfigError(f"unknown scenario '{name}' (known: {', '.join(names())})")
    return _folder().joinpath(f"{name}.toml").read_text(encoding="utf-8")


def load_builtin(name: str) -> Scenario:
    return parse_scenario(builtin_text(name), f"scenario {name} ({name}.toml)", name=name)


def load_scenario(arg: str) -> Scenario:
    """A built-in scenario by name, or a scenario TOML file by path."""
    if arg in names():
        return load_builtin(arg)
    path = Path(arg)
    if arg.endswith(".toml") or path.exists():
        return parse_scenario(read_text(path, "scenario file"), str(path), name=path.stem)
    raise UserError(f"unknown scenario '{arg}' (known: {', '.join(names())}; or give a .toml path)")
