"""The ``hydrotwin`` command: one entry point, one module per subcommand.

Each module in ``hydrotwin.adapters.cli.commands`` exposes ``HELP`` (one line), ``add_arguments(parser)`` and
``run(args) -> int``. The CLI only wires sources, the twin and sinks together.
"""

from __future__ import annotations

if __name__ == "__main__":  # python -m hydrotwin.adapters.cli.main: remember stop signals before any import
    from hydrotwin.adapters.runtime import stop_signals as _signals

    _signals.install_early()

import argparse
import importlib
import signal
import sys

from hydrotwin.twin.params import ConfigError

from hydrotwin.adapters.runtime import heap
from hydrotwin.adapters.runtime import stop_signals as signals
from hydrotwin.adapters.errors import UserError

# Order is the order of ``hydrotwin --help``.
COMMANDS = ("report", "simulate", "bench", "record", "play", "serve", "replay", "demo",
            "calibrate", "import", "whatif", "benchmark")


def _load(name: str):
    try:
        return importlib.import_module(f"hydrotwin.adapters.cli.commands.{name.replace('-', '_')}_cmd")
    except ModuleNotFoundError as exc:
        if exc.name and exc.name.startswith("hydrotwin.adapters.cli.commands."):
            return None
        raise


def version() -> str:
    """The installed distribution's version (the source tree's pyproject if not installed)."""
    from importlib.metadata import PackageNotFoundError, version as dist_version

    try:
        return dist_version("hydrotwin")
    except PackageNotFoundError:
        return "unknown (not installed)"


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The whole CLI; with ``only``, just that command's parser (the others' modules, and the
    libraries they import, are not loaded: a second of start-up for most commands)."""
    parser = argparse.ArgumentParser(
        prog="hydrotwin",
        description="Digital twin of an open-circuit hydraulic actuator.")
    parser.add_argument("--version", action="version", version=f"hydrotwin {version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMANDS if only is None else (only,):
        mod = _load(name)
        if mod is None:
            continue
        p = sub.add_parser(name, help=mod.HELP, description=mod.HELP)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run, _stops_on_signal=getattr(mod, "STOPS_ON_SIGNAL", False),
                       _settles_heap=getattr(mod, "SETTLES_HEAP", False))
    return parser


def main(argv: list[str] | None = None) -> int:
    # a SIGTERM while importing must not tear the outputs (see hydrotwin.adapters.runtime.stop_signals)
    early = signals.install_early() or signals.installed()
    heap.hold()  # no cyclic collections over the imports (hydrotwin.adapters.runtime.heap)
    try:
        return _main(argv, early)
    finally:
        heap.release()
        if early:
            signals.restore()


def _main(argv: list[str] | None, early: bool) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv == ["--version"]:  # answered without loading every command
        print(f"hydrotwin {version()}")
        return 0
    # "hydrotwin COMMAND ...": only that command is loaded; anything else (no command, --help,
    # a misspelt one) gets the whole parser and its usage
    only = argv[0] if argv and argv[0] in COMMANDS else None
    args = build_parser(only).parse_args(argv)
    if early and not args._stops_on_signal:
        first = signals.restore()  # this command stops on signals the default way
        if first == signal.SIGTERM:
            signal.raise_signal(signal.SIGTERM)
        if first == signal.SIGINT:
            return 130
    if not args._settles_heap:
        heap.release()  # a command that does not say when its start-up ends: the usual collector
    try:
        return int(args._run(args) or 0)
    except (UserError, ConfigError) as exc:
        print(f"hydrotwin {args.command}: error: {exc}", file=sys.stderr)
        return getattr(exc, "exit_code", 2)
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        return 0


if __name__ == "__main__":
    sys.exit(main())
