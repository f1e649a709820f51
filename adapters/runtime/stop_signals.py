"""SIGTERM and SIGINT that arrive before a command is ready to stop cleanly.

``hydrotwin`` (``hydrotwin.adapters.cli.main.main``) installs handlers that only remember a stop request as
the first thing it does, so a SIGTERM during the imports or while a live command opens its
buses and files no longer kills the process with half-written outputs (or a traceback, for
SIGINT). The live commands (serve, bench, record, play; ``STOPS_ON_SIGNAL = True`` in their
module) install their own handlers and then call ``requested()``: a stop that came early stops
them at once, through their normal clean shutdown. Every other command gets the previous
dispositions back before it runs, and a stop remembered until then ends it as before (SIGTERM
re-raised, SIGINT exit 130). Nothing can catch a signal that arrives before the interpreter
runs ``main``.
"""

from __future__ import annotations

import signal
import threading

SIGNALS = (signal.SIGINT, signal.SIGTERM)
_pending: list[int] = []
_saved: dict[int, object] = {}


def _remember(signum, frame) -> None:
    _pending.append(signum)


def install_early() -> bool:
    """Remember SIGINT/SIGTERM from now on (main thread only); True if installed."""
    if threading.current_thread() is not threading.main_thread() or _saved:
        return False
    _pending.clear()
    for s in SIGNALS:
        _saved[s] = signal.signal(s, _remember)
    return True


def installed() -> bool:
    return bool(_saved)


def requested() -> bool:
    """True if a SIGINT/SIGTERM came while only the early handlers were installed."""
    return bool(_pending)


def restore() -> int | None:
    """Put the previous handlers back; the first signal remembered (or None)."""
    for s, h in _saved.items():
        signal.signal(s, h)
    _saved.clear()
    return _pending[0] if _pending else None
