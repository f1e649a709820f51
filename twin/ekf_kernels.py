"""The EKF's arithmetic (its covariance algebra and dp/dt windows), one implementation chosen by
name from one table.

``KERNELS`` maps a name to the module that implements the kernels (``ekf_numpy``'s
docstring gives them): ``numpy``, the reference, always present; ``numba``, the same math
compiled, with the ``fast`` extra (``pip install 'hydrotwin[fast]'``). ``auto`` is ``numba``
where it imports and ``numpy`` otherwise. The block builder's compiled loops
(``BLOCK_KERNELS``: ``blocks_numba``) go with the same choice; its numpy code is its own.
"""

from __future__ import annotations

import importlib
from types import ModuleType

from hydrotwin.twin.params import ConfigError

KERNELS = {"numpy": "hydrotwin.twin.ekf_numpy", "numba": "hydrotwin.twin.ekf_numba"}
CHOICES = ("auto", *KERNELS)
BLOCK_KERNELS = {"numpy": None, "numba": "hydrotwin.twin.blocks_numba"}


class KernelsUnavailable(ConfigError):
    """A kernel implementation was asked for by name and cannot be loaded (a config error: the
    CLI reports it in one line, whichever command built the twin)."""


def load(name: str = "auto") -> ModuleType:
    """The kernels' module for ``name`` (one of ``CHOICES``)."""
    if name == "auto":
        try:
            return importlib.import_module(KERNELS["numba"])
        except ImportError:
            return importlib.import_module(KERNELS["numpy"])
    if name not in KERNELS:
        raise KernelsUnavailable(f"unknown EKF kernels {name!r}: choose one of {', '.join(CHOICES)}")
    try:
        return importlib.import_module(KERNELS[name])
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
    return None if module is None else importlib.import_module(module)
