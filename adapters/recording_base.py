"""What every recording reader shares (CAN and Zenoh): records out, damage reported, never a crash.

A reader reads up to damage, reports each damaged place as a :class:`Damage` and processes the
rest. After (or during) iteration the caller looks at ``reader.damage``; a command that read a
damaged file ends with :class:`hydrotwin.adapters.errors.DamagedInput` (exit 3) via :func:`damage_error`.
"""

from __future__ import annotations

import re
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple, Protocol, TypeVar, runtime_checkable

from hydrotwin.adapters.errors import DamagedInput, UserError

R_co = TypeVar("R_co", covariant=True)


@dataclass(frozen=True, slots=True)
class Damage:
    """One damaged place: ``where`` is ``file:line`` (text formats) or ``file@offset`` (bytes)."""

    where: str
    reason: str

    def __str__(self) -> str:
        return f"{self.where}: {self.reason}"


@runtime_checkable
class RecordingReader(Protocol[R_co]):
    """A recording opened for reading: iterate records; ``damage`` fills as damage is met."""

    damage: list[Damage]

    def __iter__(self) -> Iterator[R_co]: ...


class ZenohRecord(NamedTuple):
    """One received Zenoh message, raw: receive time (s, Unix epoch), key, payload bytes."""

    rt: float
    key: str
    payload: bytes


def damage_summary(damage: list[Damage]) -> str:
    """One line: how many damaged places and the first one."""
    if not damage:
        return "no damage"
    more = f" (+{len(damage) - 1} more)" if len(damage) > 1 else ""
    return f"{damage[0]}{more}"


def damage_error(damage: list[Damage]) -> DamagedInput:
    """The exception a command raises after processing a damaged recording (exit 3)."""
    return DamagedInput(f"damaged input: {damage_summary(damage)}")


def segment_path(path: str | Path, n: int, suffix: str) -> Path:
    """Segment ``n`` of a rotated recording: 0 is ``path`` itself, then ``<stem>.001<suffix>``
    (``suffix`` is the format's whole suffix, e.g. ``.log.gz``)."""
    path = Path(path)
    if n == 0:
        return path
    return path.with_name(f"{path.name[: -len(suffix)]}.{n:03d}{suffix}")


def segment_paths(path: str | Path, suffix: str) -> list[Path]:
    """``path`` and its rotated segments that exist, in order (stops at the first gap)."""
    out = [Path(path)]
    n = 1
    while (p := segment_path(path, n, suffix)).exists():
        out.append(p)
        n += 1
    return out


# ------------------------------------------------------------------ wrong files
# A file that is not a recording of its suffix's format at all (empty, a PNG or a CSV under a
# recording name) is a mistake in what was given: one line and exit 2, before anything is read.
# Damage (exit 3) is for a recording that breaks after valid content.
_SNIFF_BYTES = 4096
_LOG_LINE = re.compile(rb"^\(\S*\)\s+\S+\s+\S*#")  # candump -L: (time) iface id#data
_ASC_HEAD = (b"date", b"base", b"internal events", b"no internal events", b"//",
             b"begin triggerblock", b"end triggerblock")
_ASC_LINE = re.compile(rb"^\s*\d+(\.\d+)?\s")  # a frame or event line: timestamp first


def _printable(b: int) -> str:
    """One byte as the error line shows it: printable ASCII as itself, the rest escaped."""
    if b == 0x27:
        return "\\'"
    return chr(b) if 0x20 <= b < 0x7F else f"\\x{b:02x}"


def _line1(data: bytes) -> str:
    """The first non-blank line, shown short and printable. Every control byte is escaped: a
    raw one (a gzip header's 0x1e, a form feed) would break the one-line error in two, or
    move a terminal's cursor."""
    for raw in data.splitlines():
        if raw.strip():
            text = "".join(_printable(b) for b in raw.strip()[:40])
            return f"'{text}'" + ("..." if len(raw.strip()) > 40 else "")
    return "''"


def _head(path: Path, gz: bool) -> bytes:
    with open(path, "rb") as f:
        raw = f.read(_SNIFF_BYTES)
    if not gz:
        return raw
    if raw[:2] != b"\x1f\x8b":
        raise UserError(f"{path}: not a gzip file (starts with {raw[:8]!r})")
    d = zlib.decompressobj(wbits=31)
    try:
        out = d.decompress(raw, _SNIFF_BYTES)
    except zlib.error:
        return b"\x00"  # damaged gzip: the reader names the place (exit 3)
    if not out and d.eof:
        raise UserError(f"{path}: empty file (the gzip holds no data)")
    return out or b"\x00"


def check_recording(path: str | Path, fmt: str) -> None:
    """A one-line UserError (exit 2) if ``path`` is no recording of format ``fmt`` at all:
    "empty file", "not a candump log (line 1: ...)", "not a Vector BLF file", ... A recording
    that starts right passes, however damaged later (its reader reports that, exit 3)."""
    path = Path(path)
    try:
        if path.stat().st_size == 0:
            raise UserError(f"{path}: empty file")
        head = _head(path, fmt.endswith(".gz"))
    except OSError as exc:
        raise UserError(f"{path}: cannot read: {exc.strerror}") from None
    base = fmt.removesuffix(".gz")
    first = next((ln.strip() for ln in head.splitlines() if ln.strip()), b"")
    if base == "log" and not _LOG_LINE.match(first):
        raise UserError(f"{path}: not a candump log (line 1: {_line1(head)})")
    if base == "asc" and not (first.lower().startswith(_ASC_HEAD) or _ASC_LINE.match(first)):
        raise UserError(f"{path}: not a Vector ASC log (line 1: {_line1(head)})")
    if base == "blf" and head[:4] != b"LOGG":
        raise UserError(f"{path}: not a Vector BLF file (starts with {head[:8]!r})")
    if base == "mf4" and head[:8] not in (b"MDF     ", b"UnFinMF "):
        raise UserError(f"{path}: not an ASAM MF4 file (starts with {head[:8]!r})")
    if base == "jsonl" and not (first.startswith(b"{") and b"hydrotwin-zenoh-jsonl" in first[:200]):
        raise UserError(f"{path}: not a hydrotwin Zenoh recording (line 1: {_line1(head)})")
