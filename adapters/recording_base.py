"""What every recording reader shares (CAN and Zenoh): records out, damage reported, never a crash.

A reader reads up to damage, reports each damaged place as a :class:`Damage` and processes the
rest. After (or during) iteration the caller looks at ``reader.damage``; a command that read a
damaged file ends with :class:`hydrotwin.adapters.errors.DamagedInput` (exit 3) via :func:`damage_error`.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple, Protocol, TypeVar, runtime_checkable

from hydrotwin.adapters.errors import DamagedInput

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
