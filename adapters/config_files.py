"""Reading configuration files from disk (the core parses text, this reads it)."""

from __future__ import annotations

from pathlib import Path

from hydrotwin.twin.params import Params

from hydrotwin.adapters.errors import UserError, open_input


def read_text(path: str | Path, what: str = "file") -> str:
    p = Path(path)
    with open_input(p, what, "r", encoding="utf-8") as f:
        try:
            return f.read()
        except UnicodeDecodeError as exc:
            raise UserError(f"{p}: not UTF-8 text at byte {exc.start}") from None


def load_params(path: str | Path | None) -> Params:
    """The paper's parameters, overlaid with the config file at ``path`` if given.

    The whole file is read and checked (``load_config``): one file serves every command, and a
    command that needs only the circuit still refuses a section or key no command knows."""
    return load_config(path)[0]


def load_config(path: str | Path | None):
    """(Params, TwinConfig): the paper's defaults overlaid with the TOML file at ``path``."""
    from hydrotwin.twin.config import config_from_toml
    from hydrotwin.twin.actuator import TwinConfig

    if path is None:
        return Params(), TwinConfig()
    return config_from_toml(read_text(path, "config file"), str(path))


def load_section(path: str | Path | None, name: str) -> dict:
    """The raw table ``[name]`` of the config file (``{}`` if absent or no file), for a section
    an adapter reads itself (registered in ``hydrotwin.twin.config.SECTIONS`` with None). The
    whole file is checked first, as every command checks it."""
    import tomllib

    if path is None:
        return {}
    load_config(path)
    return tomllib.loads(read_text(path, "config file")).get(name, {})
