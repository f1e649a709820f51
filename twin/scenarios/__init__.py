"""Named scenarios shipped with the package (``<name>.toml`` here, read as package data).

``names()`` lists them; ``builtin_text(name)`` returns the TOML text; ``load_builtin(name)``
parses it with ``twin.scenario.parse_scenario``. Add a scenario by dropping a TOML file here.
"""

from __future__ import annotations

from importlib import resources

from ..params import ConfigError
from ..scenario import Scenario, parse_scenario


def names() -> list[str]:
    return sorted(p.name[:-5] for p in resources.files(__name__).iterdir()
                  if p.name.endswith(".toml"))


def builtin_text(name: str) -> str:
    if name not in names():
        raise ConfigError(f"unknown scenario '{name}' (known: {', '.join(names())})")
    return resources.files(__name__).joinpath(f"{name}.toml").read_text(encoding="utf-8")


def load_builtin(name: str) -> Scenario:
    return parse_scenario(builtin_text(name), f"scenario {name} ({name}.toml)", name=name)


__all__ = ["names", "builtin_text", "load_builtin"]
