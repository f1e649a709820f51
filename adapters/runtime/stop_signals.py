"""SIGTERM and SIGINT that arrive before a command is ready to stop cleanly.

``hydrotwin`` (``hydrotwin.adapters.cli.main.main``) installs handlers that only remember a stop request as
the first thing it does, so a SIGTERM during the imports or while a live command opens its
buses and files no longer kills the process with half-written outputs (or a traceback, for
SIGINT). The live commands (serve, bench, record, play; ``STOPS_ON_SIGNAL = True`` in their
module) then install ``install_stop``'s handlers, the only place a stop handler is made: a
signal sets their stop event, and a stop that came early sets it at once, so they end through
their normal clean shutdown. Every other command gets the previous
dispositions back before it runs, and a stop remembered until then ends it as before (SIGTERM
re-raised, SIGINT exit 130). Nothing can catch a signal that arrives before the interpreter
runs ``main``.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Callable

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


def install_stop(stop: threading.Event) -> Callable[[], None]:
    """From now on SIGINT/SIGTERM set ``stop`` (main thread only: elsewhere Python cannot
    install handlers and nothing changes); a stop requested while starting up sets it at once.
    Returns the function that puts the previous handlers back."""
    old = {}
    if threading.current_thread() is threading.main_thread():
        old = {s: signal.signal(s, lambda *_: stop.set()) for s in SIGNALS}
    if requested():
        stop.set()

    def put_back() -> None:
        for s, h in old.items():
            signal.signal(s, h)
        old.clear()

    return put_back
