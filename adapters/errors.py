"""Errors that end a command with one line and a non-zero exit, never a traceback."""


class UserError(Exception):
    """A mistake in what the user gave (a file, an address, an option): one line, exit 2."""

    exit_code = 2


class DamagedInput(UserError):
    """Input was read up to damage; the rest was processed; exit 3 says it was damaged."""

    exit_code = 3
