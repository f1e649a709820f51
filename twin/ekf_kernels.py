"""The EKF's arithmetic (its covariance algebra and dp/dt windows), one implementation chosen by
name from one table.

``KERNELS`` maps a name to the module that implements the kernels (``ekf_numpy``'s
docstring gives them): ``numpy``, the reference, always present; ``numba``, the same math
compiled, with the ``fast`` extra (``pip install 'hydrotwin[fast]'``). ``auto`` is ``numba``
where it imports and ``numpy`` otherwise. The block builder's compiled loops
(``BLOCK_KERNELS``: ``blocks_numba``) go with the same choice; its numpy code is its own.

Loading the compiled kernels sets up numba's CPU target, whose start probes for a BLAS by
importing ``scipy.linalg``: 0.2 s of CPU (0.44 against 0.22 s for the kernels' load in fresh
processes), a fifteenth of a 10-minute replay, for a library these kernels never call (they are
loops: no ``np.dot``, no ``np.linalg``). ``_blas_probe_answered_absent`` has the probe find no
``scipy.linalg`` while the kernels load; it imports as usual afterwards. Numba code that does
use ``np.dot`` or ``np.linalg`` still gets its BLAS: numba imports it again when it compiles
such a call. What the probe's answer changes is numba's ``np.correlate`` and ``np.convolve``,
which then use numba's own loop.
"""

from __future__ import annotations

import contextlib
import importlib
import sys
from collections.abc import Iterator
from types import ModuleType

from hydrotwin.twin.params import ConfigError

KERNELS = {"numpy": "hydrotwin.twin.ekf_numpy", "numba": "hydrotwin.twin.ekf_numba"}
CHOICES = ("auto", *KERNELS)
BLOCK_KERNELS = {"numpy": None, "numba": "hydrotwin.twin.blocks_numba"}


class KernelsUnavailable(ConfigError):
    """A kernel implementation was asked for by name and cannot be loaded (a config error: the
    CLI reports it in one line, whichever command built the twin)."""


@contextlib.contextmanager
def _blas_probe_answered_absent() -> Iterator[None]:
    """``scipy.linalg`` unimportable for the block's duration, unless it is loaded already or
    numba's target is set up already (its probe has run: nothing to save). Process-wide for
    that moment: a command loads its kernels before it starts threads of its own, a
    LocalCluster's worker in its warm-up; the jobs a worker of another cluster runs side by
    side import nothing of scipy.linalg (and one that loads the kernels meanwhile finds the
    entry there and leaves it to the first)."""
    if "scipy.linalg" in sys.modules or "numba.np.arraymath" in sys.modules:
        yield
        return
    sys.modules["scipy.linalg"] = None  # type: ignore[assignment]  # import raises ImportError
    try:
        yield
    finally:
        if "scipy.linalg" in sys.modules and sys.modules["scipy.linalg"] is None:
            del sys.modules["scipy.linalg"]


def _import(module: str) -> ModuleType:
    with _blas_probe_answered_absent():
        return importlib.import_module(module)


def load(name: str = "auto") -> ModuleType:
    """The kernels' module for ``name`` (one of ``CHOICES``)."""
    if name == "auto":
        try:
            return _import(KERNELS["numba"])
        except ImportError:
            return _import(KERNELS["numpy"])
    if name not in KERNELS:
        raise KernelsUnavailable(f"unknown EKF kernels {name!r}: choose one of {', '.join(CHOICES)}")
    try:
        return _import(KERNELS[name])
    except ImportError as e:
        raise KernelsUnavailable(f"EKF kernels {name!r} unavailable ({e}): "
                                 f"pip install 'hydrotwin[fast]', or choose 'numpy'") from None


def name_of(kernels: ModuleType) -> str:
    """The table's name of a loaded kernels' module."""
    return next(k for k, v in KERNELS.items() if v == kernels.__name__)


def load_blocks(name: str = "auto") -> ModuleType | None:
    """The block builder's compiled loops for the kernels ``name`` resolves to, or None (numpy:
    ``blocks``' own code)."""
    module = BLOCK_KERNELS[name_of(load(name))]
    return None if module is None else _import(module)
