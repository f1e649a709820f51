"""One policy for every file a command writes: an existing file is refused unless ``--overwrite``.

Each command lists its outputs and calls :func:`check_outputs` before it creates anything, so a
refused run leaves every file as it was, and a run never half-replaces its outputs. The writers
keep their own exclusive-create check for a file that appears meanwhile.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

from hydrotwin.adapters.errors import UserError


def add_overwrite_argument(p) -> None:
    p.add_argument("--overwrite", action="store_true",
                   help="replace existing output files (default: refuse them)")


def exists_error(path: str | Path) -> UserError:
    return UserError(f"{path}: exists (choose another name, or pass --overwrite)")


def check_outputs(paths: Iterable[str | Path | None], overwrite: bool) -> None:
    """Refuse (one line, exit 2) an output that exists unless ``overwrite``, or a directory;
    and an ``.mf4`` output this install cannot write. ``None`` and ``-`` (stdout) are skipped."""
    for p in paths:
        if p is None or str(p) == "-":
            continue
        path = Path(p)
        if path.name.endswith(".mf4"):
            from hydrotwin.adapters.can.recordings import require_mf4

            require_mf4(path)
        if path.is_dir():
            raise UserError(f"{path}: is a directory, expected a file to write")
        if path.exists() and not overwrite:
            raise exists_error(path)


def rrd_outputs(path: str | Path | None) -> list[Path]:
    """A dashboard ``.rrd`` and the segments ``<stem>.001.rrd``... of an earlier run beside it."""
    if path is None:
        return []
    from hydrotwin.adapters.recording_base import segment_paths

    return segment_paths(path, ".rrd") if str(path).endswith(".rrd") else [Path(path)]
