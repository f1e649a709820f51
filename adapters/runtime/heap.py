"""The garbage collector over a command's life: held off while it starts, its start-up frozen.

A replay or a worker imports some 200,000 objects that live as long as the process (numpy,
numba and LLVM, Rerun and pyarrow, python-can, cantools). CPython's cyclic collector walks every
tracked object at each full collection: three or four of them ran during a replay's imports
and set-up (0.12-0.19 s, timed by ``gc.callbacks``), and each later one walked them all again.
With this, a 10-minute replay took 3-5 % less CPU (least and median of 10, in turn with the code
before), its 10-actuator counterpart 4-5 %.

``hold`` turns the collector off while a command starts; ``settle``, once the command has
built what it runs, moves everything alive into the permanent generation (``gc.freeze``) and
turns the collector back on, so that the run's collections walk only what the run makes;
``release`` undoes both, so that an in-process caller (a test) gets its collector back as it
was. Reference counting frees everything as before: only cyclic garbage made during the
start-up and still uncollected at ``settle`` is kept for the process's life (some 8,000 objects
at a replay's start, about 2 MB of its peak RSS of 400 MB; collecting them there would cost a
full collection, as much as this saves).

Not for a process that runs many jobs (a Dask worker): garbage cycles of a finished job frozen
by the next would never be collected. ``replay_file`` therefore takes ``ready`` from its
caller, the CLI.
"""

from __future__ import annotations

import gc

_state = {"held": False, "was_enabled": True, "frozen": False}


def hold() -> None:
    """The command starts: no cyclic collection until ``settle`` or ``release``."""
    if _state["held"]:
        return
    _state.update(held=True, was_enabled=gc.isenabled(), frozen=False)
    gc.disable()


def settle() -> None:
    """The command has built what it runs: what is alive now is frozen, the collector on."""
    if not _state["held"] or _state["frozen"]:
        return
    gc.freeze()
    _state["frozen"] = True
    if _state["was_enabled"]:
        gc.enable()


def release() -> None:
    """The collector as it was before ``hold`` (what ``settle`` froze, collectable again)."""
    if not _state["held"]:
        return
    if _state["frozen"]:
        gc.unfreeze()
    if _state["was_enabled"]:
        gc.enable()
    _state.update(held=False, frozen=False)
