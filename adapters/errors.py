"""Errors that end a command with one line and a non-zero exit, never a traceback."""

from __future__ import annotations

from pathlib import Path


class UserError(Exception):
    """A mistake in what the user gave (a file, an address, an option): one line, exit 2."""

    exit_code = 2


class DamagedInput(UserError):
    """Input was read up to damage; the rest was processed; exit 3 says it was damaged."""

    exit_code = 3


def open_input(path: str | Path, what: str = "file", mode: str = "rb", **kw):
    """``open(path, mode)`` for reading; a missing file, a directory or another OSError is a
    one-line ``UserError`` naming the path (and ``what`` it should have been)."""
    try:
        return open(path, mode, **kw)
    except FileNotFoundError:
        raise UserError(f"{path}: {what} not found") from None
    except IsADirectoryError:
        raise UserError(f"{path}: is a directory, expected a {what}") from None
    except OSError as exc:
        raise UserError(f"{path}: cannot read: {exc.strerror}") from None
