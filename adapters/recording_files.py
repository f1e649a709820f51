"""Recording writers chosen by file suffix: one table, as python-can's ``can.Logger`` does.

The suffix names the format and what the file carries (``address.FILE_FORMATS``, the table the
readers use too); ``WRITERS`` maps what it carries to the writer class. serve ``--record``,
``record`` and ``bench`` open their files here. Every writer has ``write(record)``,
``close()``, ``paths`` and ``records``; the Zenoh one also ``write_raw(rt, key, payload)``.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from hydrotwin.adapters.address import FILE_FORMATS, file_format
from hydrotwin.adapters.errors import UserError


def _can_writer(path, *, header=None, **kw):
    from hydrotwin.adapters.can.recordings import CanRecordingWriter

    return CanRecordingWriter(path, **kw)  # CAN formats carry no header of ours


def _zenoh_writer(path, *, header=None, **kw):
    from hydrotwin.adapters.zenoh.jsonl_recording import JsonlRecordingWriter

    return JsonlRecordingWriter(path, header=header, **kw)


# what the file carries -> writer (path, header=, rotate_bytes=, rotate_s=, overwrite=)
WRITERS: dict[str, Callable[..., object]] = {"can": _can_writer, "zenoh": _zenoh_writer}


def carries(path: str | Path) -> str:
    """"can" or "zenoh" by the path's suffix; UserError for an unknown suffix."""
    fmt = file_format(str(path))
    if fmt is None:
        raise UserError(f"{path}: unknown recording suffix (known: {' '.join(FILE_FORMATS)})")
    return FILE_FORMATS["." + fmt][1]


def open_writer(path: str | Path, *, header: dict | None = None, rotate_bytes: int | None = None,
                rotate_s: float | None = None, overwrite: bool = False):
    """The writer for ``path``'s suffix (``header``: extra header fields, Zenoh JSONL only)."""
    return WRITERS[carries(path)](path, header=header, rotate_bytes=rotate_bytes, rotate_s=rotate_s,
                                  overwrite=overwrite)
