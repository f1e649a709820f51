"""Cycle selections on the command line: ``0-208,250,300-310`` or ``@file`` (one number a line)."""

from __future__ import annotations

from pathlib import Path

from hydrotwin.adapters.errors import UserError


def parse_cycles(spec: str | None) -> set[int] | None:
    """A set of cycle numbers, or None for "all"; one-line errors naming the bad item."""
    if spec is None:
        return None
    if spec.startswith("@"):
        path = Path(spec[1:])
        try:
            lines = path.read_text(encoding="utf-8").splitlines()
        except OSError as exc:
            raise UserError(f"{path}: cannot read cycle list: {exc.strerror}") from None
        out: set[int] = set()
        for n, line in enumerate(lines, 1):
            item = line.split("#", 1)[0].strip()
            if not item:
                continue
            try:
                out.update(_items(item))
            except ValueError:
                raise UserError(f"{path}:{n}: not a cycle number or range: {item[:30]!r}") from None
        return out
    try:
        return set(_items(spec))
    except ValueError:
        raise UserError(f"--cycles: expected numbers and ranges like 0-208,250 or @file, "
                        f"got {spec[:40]!r}") from None


def _items(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        a, sep, b = part.partition("-")
        lo = int(a)
        hi = int(b) if sep else lo
        if lo < 0 or hi < lo:
            raise ValueError(part)
        out.extend(range(lo, hi + 1))
    return out
