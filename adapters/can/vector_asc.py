"""Vector ASC frame lines, parsed here (not through python-can's private per-line methods).

The accepted lines and the messages they give are those of python-can 4.6's ``ASCReader``
(its test ``tests/test_vector_formats.py`` reads the same files through ``can.ASCReader``):

- classic: ``<ts> <ch> <id>[x] Rx|Tx d <dlc> <bytes...> [Length = .. BitCount = .. ID = ..]``,
  remote ``<ts> <ch> <id>[x] Rx|Tx r [<dlc>]``, error ``<ts> <ch> ErrorFrame ...``;
- CAN FD: ``<ts> CANFD <ch> Rx|Tx <id>[x] [symbolic name] <brs> <esi> <dlc hex> <data length>
  <bytes...> ...`` (data length 0: a remote frame), error ``<ts> CANFD <ch> Rx|Tx ErrorFrame``;
- ids, dlc and data bytes in the file's ``base`` (hex or dec), the FD data length in decimal;
- times are seconds after the ``Begin Triggerblock`` date (or the header's ``date``).

Channels are 0-based in the message (ASC's 1 is python-can's 0).
"""

from __future__ import annotations

import re
from datetime import datetime

import can
from can.util import dlc2len

# a frame line as python-can's ASCReader selects them (anything else is not a frame)
MESSAGE_RE = re.compile(r"\d+\.\d+\s+(\d+\s+(\w+\s+(Tx|Rx)|ErrorFrame)|CANFD)", re.ASCII | re.IGNORECASE)
TRIGGER_RE = re.compile(r"begin\s+triggerblock\s+\w+\s+(?P<datetime_string>.+)", re.IGNORECASE)
DATE_RE = re.compile(r"date\s+\w+\s+(?P<datetime_string>.+)", re.IGNORECASE)
BASE_RE = re.compile(r"base\s+(?P<base>\w+)(?:\s+timestamps\s+(?P<timestamp_format>\w+))?", re.IGNORECASE)

# month names English and German (Vector tools write the locale's), as python-can maps them
_MONTHS = {"Jan": 1, "Feb": 2, "Mar": 3, "Apr": 4, "May": 5, "Jun": 6, "Jul": 7, "Aug": 8,
           "Sep": 9, "Oct": 10, "Nov": 11, "Dec": 12, "Mär": 3, "Mai": 5, "Okt": 10, "Dez": 12}
_DATE_FORMATS = ("%m %d %I:%M:%S.%f %p %Y", "%m %d %I:%M:%S %p %Y",
                 "%m %d %H:%M:%S.%f %Y", "%m %d %H:%M:%S %Y")


def asc_datetime_to_timestamp(text: str) -> float:
    """POSIX time of an ASC date without its weekday (``Dec 15 20:45:35.123 2026``, 12-hour
    ``... 08:45:35.123 pm 2026``, without fractions, German month names), read as local time
    like python-can and Vector tools; ValueError if none of the formats fits."""
    for name, number in _MONTHS.items():
        text = text.replace(name, f"{number:02d}")
    for fmt in _DATE_FORMATS:
        try:
            return datetime.strptime(text, fmt).timestamp()
        except ValueError:
            continue
    raise ValueError(f"Incompatible datetime string {text}")


class AscLineParser:
    """Frame lines of one ASC file. ``base`` (16 or 10) and ``start_time`` (s) follow the
    file's ``base`` and ``Begin Triggerblock`` lines (:meth:`header_line`)."""

    def __init__(self) -> None:
        self.base = 16
        self.start_time = 0.0
        self.timestamps_format = "absolute"

    def header_line(self, line: str) -> bool | None:
        """Apply a ``base`` / ``date`` / ``Begin Triggerblock`` line: True if it was one, None
        if it is none of them; ValueError for a bad base or date."""
        low = line[:18].lower()
        if low.startswith("base "):
            m = BASE_RE.match(line)
            base = m.group("base") if m else ""
            if base not in ("hex", "dec"):  # python-can accepts these two, lower case
                raise ValueError(f'base should be either "hex" or "dec", not {base!r}')
            self.base = 10 if base == "dec" else 16
            self.timestamps_format = (m.group("timestamp_format") or "absolute").lower()
            return True
        if low.startswith("begin triggerblock"):
            m = TRIGGER_RE.match(line)
            if m is None:  # 'Begin Triggerblock' without a date: times stay as they are
                return True
            self.start_time = asc_datetime_to_timestamp(m.group("datetime_string"))
            return True
        if low.startswith("date "):
            m = DATE_RE.match(line)
            if m is not None:  # the start until a Triggerblock says otherwise (python-can too)
                try:
                    self.start_time = asc_datetime_to_timestamp(m.group("datetime_string"))
                except ValueError:
                    pass  # only the Triggerblock's date counts for damage
            return True
        return None

    def _id(self, text: str, kw: dict) -> None:
        if text[-1:] in ("x", "X"):
            kw["is_extended_id"] = True
            kw["arbitration_id"] = int(text[:-1], self.base)
        else:
            kw["is_extended_id"] = False
            kw["arbitration_id"] = int(text, self.base)

    def _data(self, text: str, n: int) -> bytearray:
        tokens = text.split()[:n]
        if self.base == 16:
            # two hex digits a byte, as Vector writes: one fromhex; anything else (one digit,
            # a sign, ...) byte by byte as int() reads it
            try:
                data = bytearray.fromhex(" ".join(tokens))
                if len(data) == len(tokens):
                    return data
            except ValueError:
                pass
        base = self.base
        return bytearray([int(b, base) for b in tokens])

    def parse(self, line: str) -> can.Message | None:
        """The message of a stripped line, or None if it is no frame line; ValueError,
        IndexError or TypeError for a frame line that is broken."""
        if not MESSAGE_RE.match(line):
            return None
        ts, channel, rest = line.split(None, 2)
        kw: dict = {"timestamp": float(ts) + self.start_time}
        if channel == "CANFD":
            kw["is_fd"] = True
            return self._fd(rest, kw)
        if not channel.isdigit():
            return None
        kw["channel"] = int(channel) - 1
        return self._classic(rest, kw)

    def _classic(self, line: str, kw: dict) -> can.Message:
        if line[:10].lower() == "errorframe":
            kw["is_error_frame"] = True
            return can.Message(**kw)
        parts = line.split(None, 4)  # id, direction, d|r, dlc, data and trailing fields
        if len(parts) < 3:
            raise ValueError("expected '<id> Rx|Tx d|r <dlc> <data>'")
        kw["is_rx"] = parts[1] == "Rx"
        self._id(parts[0], kw)
        if parts[2][0] in ("r", "R"):
            kw["is_remote_frame"] = True
            if len(parts) > 3 and parts[3].isdigit():
                kw["dlc"] = int(parts[3], self.base)
            return can.Message(**kw)
        if len(parts) < 4:
            raise ValueError("no DLC")
        dlc = dlc2len(int(parts[3], self.base))
        kw["dlc"] = dlc
        kw["data"] = self._data(parts[4], min(8, dlc)) if len(parts) > 4 else bytearray()
        return can.Message(**kw)

    def _fd(self, line: str, kw: dict) -> can.Message:
        channel, direction, rest = line.split(None, 2)
        kw["channel"] = int(channel) - 1
        kw["is_rx"] = direction == "Rx"
        if rest.strip()[:10].lower() == "errorframe":
            kw["is_error_frame"] = True
            return can.Message(**kw)
        ids, name_or_brs, rest = rest.split(None, 2)
        if name_or_brs.isdigit():
            brs = name_or_brs
            esi, dlc_s, len_s, data = rest.split(None, 3)
        else:  # a symbolic frame name before BRS
            brs, esi, dlc_s, len_s, data = rest.split(None, 4)
        self._id(ids, kw)
        kw["bitrate_switch"] = brs == "1"
        kw["error_state_indicator"] = esi == "1"
        dlc = int(dlc_s, self.base)
        n = int(len_s)  # the data length is decimal in both bases
        if n == 0:
            kw["is_remote_frame"] = True
            kw["dlc"] = dlc
        else:
            kw["dlc"] = n
        kw["data"] = self._data(data, n)
        return can.Message(**kw)
