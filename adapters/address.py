"""One address syntax for every place data comes from or goes to (pure: parses, never opens).

    can:<python-can interface>:<channel>   can:socketcan:vcan0, can:virtual:bench,
                                           can:udp_multicast:239.74.163.2 (the channel may hold ':')
    zenoh:<key expression>                 zenoh:hydraulics/**/telemetry
    <file path>                            recordings; the suffix chooses the format:
        .log .log.gz .asc .asc.gz .blf .mf4 .trc   CAN recordings
        .jsonl .jsonl.gz                   Zenoh telemetry recordings (hydrotwin.adapters.zenoh.jsonl_recording)
    file:<path>                            a file path that would otherwise look like a scheme

A text with no ``scheme:`` in front (a relative or absolute path, ``C:\\runs\\a.log``) is a file.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from hydrotwin.adapters.errors import UserError

# suffix (lower case) -> (format name, what the file carries)
FILE_FORMATS: dict[str, tuple[str, str]] = {
    ".log.gz": ("log.gz", "can"),
    ".log": ("log", "can"),
    ".asc.gz": ("asc.gz", "can"),
    ".asc": ("asc", "can"),
    ".trc": ("trc", "can"),
    ".blf": ("blf", "can"),
    ".mf4": ("mf4", "can"),
    ".jsonl.gz": ("jsonl.gz", "zenoh"),
    ".jsonl": ("jsonl", "zenoh"),
}
CAN_FORMATS = tuple(f for f, c in FILE_FORMATS.values() if c == "can")
ZENOH_FORMATS = tuple(f for f, c in FILE_FORMATS.values() if c == "zenoh")

# python-can 4.6 interface names (can.interfaces.VALID_INTERFACES, plus plugin-style names
# are accepted if they look like identifiers; python-can itself refuses unknown ones on open).
_INTERFACE_RE = re.compile(r"^[a-z][a-z0-9_]*$")
_SCHEME_RE = re.compile(r"^([A-Za-z][A-Za-z0-9+.\-]*):(.*)$", re.DOTALL)
_CHUNK_RE = re.compile(r"^(\*\*|\*|[^*$#?/]+|[^*#?/]*\$\*[^*#?/]*)$")


@dataclass(frozen=True, slots=True)
class Address:
    """A parsed address. ``kind`` is "can", "zenoh" or "file"; unused fields are ""."""

    kind: str
    interface: str = ""  # can: python-can interface name
    channel: str = ""  # can: channel (vcan0, bench, 239.74.163.2)
    key_expr: str = ""  # zenoh: key expression
    path: str = ""  # file: path as given
    fmt: str = ""  # file: format name (a FILE_FORMATS value: "log", "jsonl.gz", ...)

    @property
    def carries(self) -> str:
        """"can" or "zenoh": which kind of traffic this live bus or recording holds."""
        if self.kind == "file":
            return FILE_FORMATS["." + self.fmt][1]
        return self.kind

    def __str__(self) -> str:
        if self.kind == "can":
            return f"can:{self.interface}:{self.channel}"
        if self.kind == "zenoh":
            return f"zenoh:{self.key_expr}"
        return self.path


def file_format(path: str) -> str | None:
    """The format name chosen by the path's suffix, or None for an unknown suffix."""
    lower = path.lower()
    for suffix, (fmt, _) in FILE_FORMATS.items():  # ".log.gz" is tried before ".log"
        if lower.endswith(suffix) and len(lower) > len(suffix):
            return fmt
    return None


def check_key_expr(key: str, text: str | None = None) -> str:
    """Check Zenoh key-expression syntax (canonical form) without importing zenoh."""
    where = text if text is not None else key
    if not key:
        raise UserError(f"address {where!r}: empty Zenoh key expression")
    if key.startswith("/") or key.endswith("/") or "//" in key:
        raise UserError(f"address {where!r}: Zenoh key expression may not start or end "
                        "with '/' or contain '//'")
    if any(c.isspace() for c in key):
        raise UserError(f"address {where!r}: Zenoh key expression may not contain spaces")
    chunks = key.split("/")
    for chunk in chunks:
        if not _CHUNK_RE.match(chunk):
            raise UserError(f"address {where!r}: bad Zenoh key chunk {chunk!r} "
                            "(use '*', '**', or text without '*', '$', '#', '?')")
    for a, b in zip(chunks, chunks[1:]):
        if a == "**" and b in ("**", "*"):
            raise UserError(f"address {where!r}: non-canonical Zenoh key expression "
                            f"('**/{b}'); write it as '{b}/**'" if b == "*" else
                            f"address {where!r}: '**/**' is not canonical; write '**'")
    return key


def parse_address(text: str) -> Address:
    """Parse ``text`` into an :class:`Address`; a bad address raises a one-line UserError."""
    if not isinstance(text, str) or not text.strip():
        raise UserError("empty address (expected can:<interface>:<channel>, zenoh:<key>, "
                        "or a recording file path)")
    text = text.strip()
    m = _SCHEME_RE.match(text)
    # "C:\x" and "C:/x" are Windows drive paths, not schemes
    if m and not (len(m.group(1)) == 1 and (m.group(2)[:1] in ("\\", "/") or m.group(2) == "")):
        scheme, rest = m.group(1).lower(), m.group(2)
        if scheme == "can":
            return _parse_can(text, rest)
        if scheme == "zenoh":
            return Address(kind="zenoh", key_expr=check_key_expr(rest, text))
        if scheme == "file":
            return _parse_file(text, rest)
        raise UserError(f"address {text!r}: unknown scheme {m.group(1)!r} "
                        "(expected can:, zenoh:, file: or a recording file path)")
    return _parse_file(text, text)


def _parse_can(text: str, rest: str) -> Address:
    interface, sep, channel = rest.partition(":")
    if not sep or not interface or not channel:
        raise UserError(f"address {text!r}: expected can:<interface>:<channel>, "
                        "e.g. can:socketcan:vcan0 or can:virtual:bench")
    if not _INTERFACE_RE.match(interface):
        raise UserError(f"address {text!r}: bad python-can interface name {interface!r}")
    if any(c.isspace() for c in channel):
        raise UserError(f"address {text!r}: CAN channel may not contain spaces")
    return Address(kind="can", interface=interface, channel=channel)


def _parse_file(text: str, path: str) -> Address:
    if not path:
        raise UserError(f"address {text!r}: empty file path")
    fmt = file_format(path)
    if fmt is None:
        known = " ".join(FILE_FORMATS)
        raise UserError(f"address {text!r}: unknown recording suffix (known: {known})")
    return Address(kind="file", path=path, fmt=fmt)
