"""CAN recordings: candump ``.log`` / ``.log.gz``, Vector ``.asc`` / ``.blf``, ASAM ``.mf4``
(and, read only, Vector ``.asc.gz`` and PCAN-View ``.trc``: logs of other tools).

Like python-can: one writer and one reader interface, the implementation chosen by the suffix;
the frames go through python-can's own writers (CanutilsLogWriter, ASCWriter, MF4Writer) or
our BLF writer (``vector_blf``: python-can's has no public flush); ``.log``, ``.asc`` and
``.blf`` are parsed here (``vector_asc``, ``vector_blf``; python-can's readers are the tests'
reference), ``.mf4`` and ``.trc`` read through python-can's readers; damage is reported, never
raised.

Writing (:class:`CanRecordingWriter`): a background thread flushes every ``flush_interval_s``
(0.5 s), so a ``kill -9`` loses at most about the last second for ``.log``, ``.log.gz`` (gzip
``Z_SYNC_FLUSH``), ``.asc`` (no ``End TriggerBlock`` then: reported as truncation) and ``.blf``
(the pending objects are compressed and written as a container at each flush, and the
file header's object count and sizes rewritten). ``.mf4`` cannot be flushed: asammdf writes the
file on close, so a ``kill -9`` loses the whole open segment; bound the loss with time rotation
(``rotate_s=1`` loses at most 1 s, at one file per second). Rotation by size (bytes written, as
the writer estimates it) and/or time starts segment ``<stem>.001<suffix>``, ``.002``, ...

Reading (:func:`open_reader`): iterate ``can.Message``s of a file and its rotated segments in order;
``reader.damage`` lists each damaged place as ``file:line`` (text formats; the bad line is skipped
and reading goes on) or ``file@byte offset`` (binary and gzip; reading stops there).
"""

from __future__ import annotations

import functools
import gzip
import io
import os
import re
import struct
import threading
import time
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

from hydrotwin.adapters import recording_base
from hydrotwin.adapters.address import CAN_FORMATS, file_format
from hydrotwin.adapters.errors import UserError
from hydrotwin.adapters.recording_base import Damage

if TYPE_CHECKING:
    import can

# python-can (and the Vector formats' modules, which use it) is imported where a format needs
# it, not here: its import brings its MF4 support's asammdf and pandas, and a .log replay reads
# frame arrays (iter_log_arrays) without a can.Message

CAN_ERR_FLAG = 0x20000000
_CHUNK = 64 * 1024


def can_format(path: str | Path) -> str:
    fmt = file_format(str(path))
    if fmt not in CAN_FORMATS:
        raise UserError(f"{path}: not a CAN recording (suffixes: .log .log.gz .asc .asc.gz .blf .mf4 .trc)")
    return fmt


def _suffix(path: Path) -> str:
    return "." + can_format(path)


def segment_path(path: str | Path, n: int) -> Path:
    """Segment ``n`` of a rotated recording: 0 is ``path`` itself, then ``<stem>.001<suffix>``."""
    return recording_base.segment_path(path, n, _suffix(Path(path)))


def segment_paths(path: str | Path) -> list[Path]:
    """``path`` and its rotated segments that exist, in order (stops at the first gap)."""
    return recording_base.segment_paths(path, _suffix(Path(path)))


# ------------------------------------------------------------------------------------- writing
def require_mf4(path: str | Path, verb: str = "writing") -> None:
    """A one-line error naming the extra if ``.mf4`` cannot be written here (asammdf missing);
    checked before any file is created, so a failed run leaves nothing behind."""
    if file_format(str(path)) != "mf4":
        return
    try:
        from can.io import mf4
    except ImportError:  # python-can without its mf4 module
        mf4 = None
    if mf4 is None or getattr(mf4, "asammdf", None) is None:
        raise UserError(f"{path}: {verb} .mf4 needs asammdf: pip install 'hydrotwin[mf4]'")


@functools.cache
def _asc_writer() -> type:
    from can.io.asc import ASCWriter

    class _AscWriter(ASCWriter):
        """python-can's ASCWriter with the dates' milliseconds in three digits: 4.6.1 writes
        5 ms as ``.5``, which every reader (python-can's, ours, Vector's) takes for 500 ms."""

        FORMAT_DATE = "%a %b %d %H:%M:%S.{:03d} %Y"

    return _AscWriter


class _Segment:
    """One open file with its python-can writer and how to flush it."""

    def __init__(self, path: Path, fmt: str, overwrite: bool) -> None:
        self.fmt = fmt
        if fmt == "mf4":
            require_mf4(path)
        if fmt in ("asc.gz", "trc"):  # read (logs of other tools), not written
            raise UserError(f"{path}: .{fmt} is read, not written (write .log .log.gz .asc .blf .mf4)")
        mode = "wb" if overwrite else "xb"
        try:
            self.raw = open(path, mode)
        except FileExistsError:
            raise UserError(f"{path}: exists (choose another name, or pass --overwrite)") from None
        except OSError as exc:
            raise UserError(f"{path}: cannot write: {exc.strerror}") from None
        self.gz = None
        if fmt in ("log", "log.gz"):
            from can.io.canutils import CanutilsLogWriter
        if fmt == "log":
            self.text = io.TextIOWrapper(self.raw, encoding="ascii", newline="\n")
            self.writer = CanutilsLogWriter(self.text, channel="can0")
        elif fmt == "log.gz":
            self.gz = gzip.GzipFile(filename=path.name[:-3], mode="wb", fileobj=self.raw)
            self.text = io.TextIOWrapper(self.gz, encoding="ascii", newline="\n")
            self.writer = CanutilsLogWriter(self.text, channel="can0")
        elif fmt == "asc":
            self.text = io.TextIOWrapper(self.raw, encoding="ascii", newline="\n")
            self.writer = _asc_writer()(self.text, channel=1)
        elif fmt == "blf":
            from hydrotwin.adapters.can import vector_blf

            self.writer = vector_blf.BlfWriter(self.raw)  # ours: it has a public flush
        elif fmt == "mf4":
            try:
                from can.io.mf4 import MF4Writer
                self.writer = MF4Writer(self.raw)
            except (ImportError, NotImplementedError):
                self.raw.close()
                path.unlink(missing_ok=True)  # never an empty output behind
                raise UserError(f"{path}: writing .mf4 needs asammdf: pip install 'hydrotwin[mf4]'") from None
        self.start = time.monotonic()

    def write(self, msg: can.Message) -> None:
        if self.fmt in ("log", "log.gz"):
            msg.channel = "can0"  # the bus's channel name (a multicast group...) is no ifname
        self.writer.on_message_received(msg)

    def size(self) -> int:
        if self.gz is not None:
            return self.raw.tell()
        try:
            return self.writer.file_size()
        except (OSError, ValueError, AttributeError):
            return 0

    def flush(self) -> None:
        fmt = self.fmt
        if fmt in ("log", "asc"):
            self.text.flush()
        elif fmt == "log.gz":
            self.text.flush()
            self.gz.flush(zlib.Z_SYNC_FLUSH)
        elif fmt == "blf":
            self.writer.flush()  # pending objects as a container, the header rewritten
        # mf4: nothing can be flushed (see module docstring)

    def close(self) -> None:
        self.writer.stop()  # python-can writers flush, finish (ASC trailer, BLF header, MF4 save) and close
        if not self.raw.closed:
            self.raw.close()


class CanRecordingWriter:
    """Write ``can.Message``s to ``path`` in the format of its suffix; thread-safe; a context
    manager. ``rotate_bytes`` / ``rotate_s``: new segment after that size or time."""

    def __init__(self, path: str | Path, *, rotate_bytes: int | None = None,
                 rotate_s: float | None = None, flush_interval_s: float = 0.5,
                 overwrite: bool = False) -> None:
        self.path = Path(path)
        self.fmt = can_format(self.path)
        self.rotate_bytes = rotate_bytes
        self.rotate_s = rotate_s
        self.flush_interval_s = flush_interval_s
        self.overwrite = overwrite
        self.segment = -1
        self.paths: list[Path] = []
        self.records = 0
        self._seg_records = 0
        self._lock = threading.Lock()
        self._seg: _Segment | None = None
        self._closed = False
        self._dirty = False
        require_mf4(self.path)
        self._open_next()
        self._stop = threading.Event()
        self._flusher = threading.Thread(target=self._flush_loop, name="can-rec-flush", daemon=True)
        self._flusher.start()

    def _open_next(self) -> None:
        if self._seg is not None:
            self._seg.close()
            self._seg = None
        self.segment += 1
        p = segment_path(self.path, self.segment)
        self._seg = _Segment(p, self.fmt, self.overwrite)
        self.paths.append(p)
        self._seg_records = 0

    def _due_rotation(self) -> bool:
        if self.rotate_s is not None and time.monotonic() - self._seg.start >= self.rotate_s:
            return True
        return (self.rotate_bytes is not None and self._seg_records % 64 == 0
                and self._seg.size() >= self.rotate_bytes)

    def write(self, msg: can.Message) -> None:
        with self._lock:
            if self._closed:
                raise ValueError("write to a closed recording")
            if self._seg_records and self._due_rotation():
                self._open_next()
            self._seg.write(msg)
            self._seg_records += 1
            self.records += 1
            self._dirty = True

    __call__ = write  # usable as a can.Listener-like callable

    def flush(self) -> None:
        with self._lock:
            if self._seg is not None and not self._closed:
                self._seg.flush()
                self._dirty = False

    def _flush_loop(self) -> None:
        while not self._stop.wait(self.flush_interval_s):
            with self._lock:
                if self._closed:
                    return
                try:
                    if self.rotate_s is not None and self._seg_records and self._due_rotation():
                        self._open_next()  # time rotation also while the bus is quiet
                    elif self._dirty:
                        self._seg.flush()
                        self._dirty = False
                except (OSError, ValueError):
                    pass  # reported by the next write or close

    def close(self) -> None:
        self._stop.set()
        with self._lock:
            if self._closed:
                return
            self._closed = True
            if self._seg is not None:
                self._seg.close()
                self._seg = None
        if self._flusher is not threading.current_thread():
            self._flusher.join(timeout=5)

    def __enter__(self) -> CanRecordingWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# ------------------------------------------------------------------------------------- reading
class _FileReader:
    """Base of the per-format readers of one file: ``damage`` fills during iteration."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.damage: list[Damage] = []

    def _damage(self, where: str, reason: str) -> None:
        self.damage.append(Damage(where, reason))

    def __iter__(self) -> Iterator[can.Message]:
        raise NotImplementedError


_LOG_RE = re.compile(r"^\((\d+(?:\.\d*)?)\)\s+(\S+)\s+([0-9A-Fa-f]{1,8})#(\S*?)(?:\s+([RT]))?$")
_HEX_RE = re.compile(r"^(?:[0-9A-Fa-f]{2})*$")


def parse_log_line(line: str) -> can.Message:
    """One candump ``-L`` line (as python-can's CanutilsLogWriter and can-utils write it);
    ValueError says what is wrong."""
    import can

    m = _LOG_RE.match(line)
    if m is None:
        raise ValueError("not a candump -L line '(time) iface id#data'")
    ts, chan, ids, data, direction = m.groups()
    can_id = int(ids, 16)
    is_rx = direction != "T"
    if can_id & CAN_ERR_FLAG and len(ids) == 8:
        return can.Message(timestamp=float(ts), is_error_frame=True, channel=chan, is_rx=is_rx)
    ext = len(ids) > 3
    if ext and len(ids) != 8 or not ext and can_id > 0x7FF:
        raise ValueError(f"bad CAN id {ids!r}")
    kw = dict(timestamp=float(ts), arbitration_id=can_id & 0x1FFFFFFF, is_extended_id=ext,
              channel=chan, is_rx=is_rx)
    if data[:1] == "#":  # CAN FD: ##<flags><data>
        if len(data) < 2 or data[1] not in "0123456789ABCDEFabcdef" or not _HEX_RE.match(data[2:]):
            raise ValueError("bad CAN FD data")
        flags = int(data[1], 16)
        payload = bytes.fromhex(data[2:])
        if len(payload) > 64:
            raise ValueError("CAN FD data longer than 64 bytes")
        return can.Message(data=payload, is_fd=True, bitrate_switch=bool(flags & 1),
                           error_state_indicator=bool(flags & 2), **kw)
    if data[:1] in ("R", "r"):
        dlc = int(data[1:]) if data[1:].isdigit() else 0
        if data[1:] and not data[1:].isdigit() or dlc > 8:
            raise ValueError("bad remote frame length")
        return can.Message(is_remote_frame=True, dlc=dlc, **kw)
    if not _HEX_RE.match(data) or len(data) > 16:
        raise ValueError("bad data bytes (expected up to 8 bytes as hex pairs)")
    return can.Message(data=bytes.fromhex(data), **kw)


class LogFileReader(_FileReader):
    """candump ``.log`` / ``.log.gz``, parsed line by line: a bad line is reported and skipped."""

    def _text_chunks(self, chunk_bytes: int = _CHUNK) -> Iterator[tuple[int, bytes, bool]]:
        """(number of the first line, text of whole lines without the last newline, True) per
        chunk read, then (line number, incomplete last line, False) if the file ends inside a
        line — gzip decoded in chunks to locate damage."""
        gz = self.path.name.lower().endswith(".gz")
        with open(self.path, "rb") as f:
            d = zlib.decompressobj(16 + zlib.MAX_WBITS) if gz else None
            buf = b""
            lineno = 0
            offset = 0
            while True:
                chunk = f.read(chunk_bytes)
                if d is not None:
                    if not chunk:
                        if not d.eof:
                            if offset == 0:
                                self._damage(f"{self.path}@0", "empty gzip file")
                            else:
                                self._damage(f"{self.path}@{offset}", "gzip stream truncated")
                        out = b""
                    else:
                        out, bad, exc = inflate_until_error(d, chunk)
                        if bad is not None:
                            self._damage(f"{self.path}@{offset + bad}", f"corrupt gzip data ({exc})")
                            chunk = b""
                        else:
                            if d.eof and d.unused_data:
                                # a second gzip member (concatenated files): decode it too
                                rest = d.unused_data
                                d = zlib.decompressobj(16 + zlib.MAX_WBITS)
                                out += d.decompress(rest)
                else:
                    out = chunk
                    if not chunk and offset == 0:
                        self._damage(f"{self.path}@0", "empty file")
                offset += len(chunk)
                buf += out
                cut = buf.rfind(b"\n")
                if cut >= 0:
                    text, buf = buf[:cut], buf[cut + 1:]
                    yield lineno + 1, text, True
                    lineno += text.count(b"\n") + 1
                if not chunk:
                    break
            if buf:
                yield lineno + 1, buf, False

    def _lines(self) -> Iterator[tuple[int, bytes, bool]]:
        """(line number, line bytes, complete?)."""
        for first, text, complete in self._text_chunks():
            if not complete:
                yield first, text, False
                continue
            for i, line in enumerate(text.split(b"\n")):
                yield first + i, line, True


    def parse_line(self, lineno: int, raw: bytes) -> can.Message | None:
        """One complete line: the frame, or None for a blank line or damage (reported)."""
        try:
            line = raw.decode("ascii").strip()
        except UnicodeDecodeError:
            self._damage(f"{self.path}:{lineno}", "not ASCII text")
            return None
        if not line:
            return None
        try:
            return parse_log_line(line)
        except ValueError as exc:
            self._damage(f"{self.path}:{lineno}", str(exc))
            return None

    def __iter__(self) -> Iterator[can.Message]:
        for lineno, raw, complete in self._lines():
            if not complete:
                self._damage(f"{self.path}:{lineno}", "truncated last line (no newline)")
                continue
            m = self.parse_line(lineno, raw)
            if m is not None:
                yield m


def inflate_until_error(d, data: bytes) -> tuple[bytes, int | None, Exception | None]:
    """Decompress ``data`` with zlib object ``d``: (output, None, None), or on corrupt data the
    output up to the damage, the offset in ``data`` (to 16 bytes) where it fails, the error."""
    before = d.copy()
    try:
        return d.decompress(data), None, None
    except zlib.error as exc:
        out = []
        for i in range(0, len(data), 16):
            try:
                out.append(before.decompress(data[i:i + 16]))
            except zlib.error:
                return b"".join(out), i, exc
        return b"".join(out), 0, exc


# Event lines Vector tools (CANalyzer, CANoe) write between frames: counted by kind, never
# damage. Kinds: chip status, statistic, J1939 transport protocol, error frame (with or
# without details, classic or FD), start of measurement, trigger, system variables, log events.
ASC_EVENTS = (
    ("chip status", re.compile(r"^\d+\.\d+\s+CAN(FD)?\s+\d+\s+(Rx\s+|Tx\s+)?Status:", re.I)),
    ("statistic", re.compile(r"^\d+\.\d+\s+(CANFD\s+)?\d+\s+(Rx\s+|Tx\s+)?Statistic:", re.I)),
    ("J1939TP", re.compile(r"^\d+\.\d+\s+\d+\s+J1939TP\b", re.I)),
    ("error frame", re.compile(r"^\d+\.\d+\s+(CANFD\s+)?\d+\s+(Rx\s+|Tx\s+)?ErrorFrame\b", re.I)),
    ("trigger", re.compile(r"^\d+\.\d+\s+(log trigger event|trigger|pre-?trigger)\b", re.I)),
    ("system variable", re.compile(r"^\d+\.\d+\s+SV:", re.I)),
    ("log event", re.compile(r"^\d+\.\d+\s+(\d+\s+)?(Log|Comment|Marker|Begin|End)\b.*", re.I)),
)


def asc_event_kind(line: str) -> str | None:
    """The kind of a Vector event line (``ASC_EVENTS``), or None."""
    for kind, rx in ASC_EVENTS:
        if rx.match(line):
            return kind
    return None


class AscFileReader(_FileReader):
    """Vector ``.asc`` / ``.asc.gz``, line by line (``vector_asc``): a line that is neither a
    known header/event line nor a valid frame is reported. Vector event lines (chip status,
    ``Statistic:``, ``J1939TP``, error frames with details, ...) are counted in ``events`` by
    kind; a missing ``End TriggerBlock`` is a note (``notes``), not damage: Vector tools cut
    short and python-can's own test logs leave it out."""

    _KNOWN = re.compile(r"^(date |base |internal events|no internal events|Begin Triggerblock|"
                        r"End TriggerBlock|//|\d+\.\d+\s+Start of measurement)", re.IGNORECASE)

    def __iter__(self) -> Iterator[can.Message]:
        from collections import Counter

        from hydrotwin.adapters.can.vector_asc import AscLineParser

        self.events: Counter = getattr(self, "events", None) or Counter()
        self.notes: list[str] = getattr(self, "notes", None) or []
        try:
            text = (gzip.open(self.path, "rb") if str(self.path).lower().endswith(".gz")
                    else open(self.path, "rb"))
        except OSError as exc:
            self._damage(f"{self.path}:0", f"cannot read: {exc.strerror}")
            return
        with text:
            # times are absolute (from the 'Begin Triggerblock' date)
            rd = AscLineParser()
            ended = False
            lineno = 0
            for lineno, raw in enumerate(text, 1):
                if not raw.endswith(b"\n"):
                    self._damage(f"{self.path}:{lineno}", "truncated last line (no newline)")
                    continue
                try:
                    line = raw.decode("ascii").strip()
                except UnicodeDecodeError:
                    if not raw.lstrip()[:18].lower().startswith((b"begin triggerblock", b"date ")):
                        self._damage(f"{self.path}:{lineno}", "not ASCII text")
                        continue
                    # a date of a German Vector install ('Mär'): UTF-8 or Windows' cp1252
                    try:
                        line = raw.decode("utf-8").strip()
                    except UnicodeDecodeError:
                        line = raw.decode("cp1252", "replace").strip()
                if not line:
                    continue
                if not line[0].isdigit():  # header lines (frame and event lines start with a time)
                    low = line[:18].lower()
                    if low.startswith("end triggerblock"):
                        ended = True
                    if low.startswith(("base ", "begin triggerblock", "date ")):
                        try:
                            rd.header_line(line)
                        except ValueError as exc:
                            what = "date" if low.startswith("begin") else "base"
                            self._damage(f"{self.path}:{lineno}", f"bad {what} ({exc})")
                        continue
                if self._KNOWN.match(line):
                    continue
                msg = None
                try:
                    msg = rd.parse(line)
                except (ValueError, IndexError, KeyError, TypeError) as exc:
                    self._damage(f"{self.path}:{lineno}", f"bad frame ({exc})")
                    continue
                if msg is None:
                    kind = asc_event_kind(line)
                    if kind is not None:
                        self.events[kind] += 1
                        continue
                    self._damage(f"{self.path}:{lineno}", "not an ASC frame or known event line")
                    continue
                if msg.is_error_frame:  # an error frame is a bus event, not telemetry
                    self.events["error frame"] += 1
                yield msg
            if not ended:
                self.notes.append(f"{self.path}: no 'End TriggerBlock' (cut short, or written "
                                  f"by a tool that leaves it out); every frame before it was read")


class BlfFileReader(_FileReader):
    """Vector ``.blf`` (``vector_blf``), each container checked: a bad object
    signature, a size beyond the end of the file, bad zlib data or an object cut off at the end
    is reported with its byte offset, and reading stops there."""

    def __iter__(self) -> Iterator[can.Message]:
        from hydrotwin.adapters.can import vector_blf

        try:
            f = open(self.path, "rb")
        except OSError as exc:
            self._damage(f"{self.path}@0", f"cannot read: {exc.strerror}")
            return
        with f:
            size = os.fstat(f.fileno()).st_size
            try:
                rd = vector_blf.BlfObjectParser(vector_blf.read_file_header(f))
            except (vector_blf.BlfParseError, struct.error) as exc:  # struct.error: short header
                self._damage(f"{self.path}@0", f"bad BLF file header ({type(exc).__name__}: {exc})")
                return
            base = vector_blf.OBJ_BASE
            container = vector_blf.CONTAINER
            while True:
                pos = f.tell()
                head = f.read(base.size)
                if not head:
                    break
                if len(head) < base.size:
                    self._damage(f"{self.path}@{pos}", "truncated object header")
                    return
                sig, _, _, obj_size, obj_type = base.unpack(head)
                if sig != b"LOBJ" or obj_size < base.size:
                    self._damage(f"{self.path}@{pos}", "bad object signature or size")
                    return
                cut = pos + obj_size > size
                obj = f.read(obj_size - base.size)
                f.read(obj_size % 4)
                if obj_type != vector_blf.LOG_CONTAINER:
                    if cut:
                        self._damage(f"{self.path}@{pos}", "object cut off by end of file")
                        return
                    continue
                if len(obj) < container.size:
                    self._damage(f"{self.path}@{pos}", "container cut off by end of file")
                    return
                method, usize = container.unpack_from(obj)
                payload = obj[container.size:]
                problem = None
                if method == vector_blf.ZLIB_DEFLATE:
                    data, bad, exc = inflate_until_error(zlib.decompressobj(), payload)
                    if bad is not None:
                        problem = (pos + base.size + container.size + bad, f"bad zlib data ({exc})")
                elif method == vector_blf.NO_COMPRESSION:
                    data = payload
                else:
                    self._damage(f"{self.path}@{pos}", f"unknown compression method {method}")
                    return
                if problem is None and cut:
                    problem = (size, f"container at byte {pos} cut off by end of file")
                elif problem is None and len(data) != usize:
                    problem = (pos, f"container holds {len(data)} bytes, header says {usize}")
                got = []
                try:
                    # frames complete up to the damage; an object split over two containers
                    # waits in rd.tail
                    for m in rd.parse_container(data):
                        got.append(m)
                except (vector_blf.BlfParseError, struct.error, ValueError, TypeError) as exc:
                    problem = problem or (pos, f"bad object in container ({type(exc).__name__}: {exc})")
                yield from got
                if problem is not None:
                    self._damage(f"{self.path}@{problem[0]}", problem[1])
                    return
            if rd.tail:
                self._damage(f"{self.path}@{size}", f"last object incomplete ({len(rd.tail)} bytes)")


class Mf4FileReader(_FileReader):
    """ASAM ``.mf4`` through python-can's MF4Reader (asammdf). MF4 is not a stream: a file that
    asammdf cannot open is reported as damaged at byte 0 and gives no frames."""

    def __iter__(self) -> Iterator[can.Message]:
        try:
            from can.io.mf4 import MF4Reader
        except ImportError:
            self._damage(f"{self.path}@0", "reading .mf4 needs asammdf: pip install 'hydrotwin[mf4]'")
            return
        try:
            if os.path.getsize(self.path) == 0:
                raise ValueError("empty file")
            rd = MF4Reader(str(self.path))
        except Exception as exc:  # asammdf raises many kinds on damaged files
            self._damage(f"{self.path}@0", f"not a readable MF4 file ({type(exc).__name__}: {exc})")
            rd = None
        if rd is None:
            _quiet_collect()  # asammdf's half-built MDF4 complains in __del__
            return
        n = 0
        try:
            for msg in rd:
                n += 1
                yield msg
        except Exception as exc:
            self._damage(f"{self.path}@0", f"MF4 data unreadable (not locatable) after {n} frames ({type(exc).__name__}: {exc})")
        finally:
            try:
                rd.stop()
            except Exception:
                pass


def _quiet_collect() -> None:
    import gc
    import sys
    hook = sys.unraisablehook
    sys.unraisablehook = lambda _u: None
    try:
        gc.collect()
    finally:
        sys.unraisablehook = hook


class TrcFileReader(_FileReader):
    """PCAN-View ``.trc`` (versions 1.0-2.1) through python-can's TRCReader: a line it cannot
    parse is reported with its line number and reading goes on."""

    def __iter__(self) -> Iterator[can.Message]:
        import logging

        from can.io.trc import TRCReader

        log = logging.getLogger("can.io.trc")
        bad: list[str] = []

        class _Catch(logging.Handler):
            def emit(self, record) -> None:  # TRCReader logs the lines it cannot parse
                bad.append(record.getMessage())

        h = _Catch(logging.INFO)
        log.addHandler(h)
        try:
            try:
                rd = TRCReader(str(self.path))
            except (OSError, ValueError, UnicodeDecodeError) as exc:
                self._damage(f"{self.path}:0", f"not a readable TRC file ({exc})")
                return
            with rd:
                n = 0
                try:
                    for msg in rd:
                        n += 1
                        yield msg
                except (ValueError, IndexError, UnicodeDecodeError) as exc:
                    self._damage(f"{self.path}:?", f"bad line after {n} frames ({exc})")
        finally:
            log.removeHandler(h)
        for b in bad:
            self._damage(f"{self.path}", " ".join(b.split())[:160])


_READERS = {"log": LogFileReader, "log.gz": LogFileReader, "asc": AscFileReader,
            "asc.gz": AscFileReader, "blf": BlfFileReader, "mf4": Mf4FileReader,
            "trc": TrcFileReader}


class CanRecordingReader:
    """Frames of a recording and its rotated segments, in order; ``damage`` fills as read."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.fmt = can_format(self.path)
        if not self.path.exists():
            raise UserError(f"{self.path}: no such file")
        require_mf4(self.path, "reading")
        self.paths = segment_paths(self.path)
        self.damage: list[Damage] = []
        self.records = 0
        from collections import Counter
        self.events: Counter = Counter()  # Vector event lines by kind (never damage)
        self.notes: list[str] = []        # worth saying, not damage (no End TriggerBlock)

    def __iter__(self) -> Iterator[can.Message]:
        for p in self.paths:
            r = _READERS[self.fmt](p)
            try:
                for msg in r:
                    self.records += 1
                    yield msg
            finally:
                self.damage.extend(r.damage)
                self.events.update(getattr(r, "events", {}))
                self.notes.extend(getattr(r, "notes", []))


def open_reader(path: str | Path) -> CanRecordingReader:
    """The reader of a CAN recording (format by suffix); UserError for a bad suffix/missing file."""
    return CanRecordingReader(path)


def read_recording(path: str | Path) -> tuple[list[can.Message], list[Damage]]:
    """All frames up to damage, and the damage."""
    r = open_reader(path)
    return list(r), r.damage


_HEX_LUT = None


def _hex_lut():
    import numpy as np

    global _HEX_LUT
    if _HEX_LUT is None:
        lut = np.full(256, 255, np.uint8)
        for i, ch in enumerate(b"0123456789abcdef"):
            lut[ch] = i
        for i, ch in enumerate(b"ABCDEF"):
            lut[ch] = 10 + i
        _HEX_LUT = lut
    return _HEX_LUT


def _each_row_all(cond):
    """``cond.all(axis=1)`` of a 2-D mask, or True where the whole mask is: a reduction over the
    whole is some 20 times cheaper than one per row, and in a logger's file every row passes."""
    return True if cond.all() else cond.all(axis=1)


def _parse_fixed(arr, starts, L, M=None):
    """Vectorised parse of candump lines that all have length ``L`` and the layout of the first
    one: ``(secs.frac) iface iii#hexdata[ R|T]`` (or an 8-digit 29-bit id). Returns (ok mask,
    ts, ids, data[n,8], dlc, extended); rows that do not match exactly are left to the
    line-by-line parser. ``M``, the lines as rows of bytes, if the caller has them (a chunk of
    lines of one length is ``arr`` reshaped, without a copy)."""
    import numpy as np

    n = len(starts)
    first = bytes(arr[starts[0]:starts[0] + L])
    close = first.find(b")")
    dot = first.find(b".", 0, close)
    sp1 = first.find(b" ", close)
    sp2 = first.find(b" ", sp1 + 1)
    hsh = first.find(b"#", sp2)
    suffix = 2 if first[-2:] in (b" R", b" T") else 0
    ndata = L - suffix - hsh - 1
    if (first[:1] != b"(" or close < 0 or dot < 2 or sp1 != close + 1 or sp2 < 0
            or hsh - sp2 - 1 not in (3, 8) or ndata % 2 or ndata > 16 or first[hsh + 1:hsh + 2] in (b"#", b"R", b"r")
            or close - dot - 1 < 1):
        return np.zeros(n, bool), None, None, None, None, False
    if M is None:
        M = arr[starts[:, None] + np.arange(L)[None, :]]
    ok = (M[:, 0] == 40) & (M[:, close] == 41) & (M[:, dot] == 46) & (M[:, sp1] == 32) \
        & (M[:, sp2] == 32) & (M[:, hsh] == 35)
    if sp2 - sp1 > 1:
        ok &= _each_row_all(M[:, sp1 + 1:sp2] > 32)
    else:
        ok &= False
    if suffix:
        ok &= (M[:, L - 2] == 32) & ((M[:, L - 1] == 82) | (M[:, L - 1] == 84))
    # each digit's value; a byte that is no digit wraps past 9 (uint8) and fails the row
    digits = np.concatenate([M[:, 1:dot], M[:, dot + 1:close]], axis=1) - np.uint8(48)
    ok &= _each_row_all(digits <= 9)
    lut = _hex_lut()
    hexes = np.take(lut, M[:, sp2 + 1:hsh])
    dat = np.take(lut, M[:, hsh + 1:hsh + 1 + ndata])
    ok &= _each_row_all(hexes < 16)
    ok &= _each_row_all(dat < 16)
    nd = digits.shape[1]
    if nd > 17:  # beyond what int64 holds exactly: leave to the line parser
        return np.zeros(n, bool), None, None, None, None, False
    # integer products, exact (a failed row's value, at most 255 a digit, stays below 2**63)
    weights = 10 ** np.arange(nd - 1, -1, -1, dtype=np.int64)
    whole = digits.astype(np.int64) @ weights
    ts = whole.astype(np.float64) / float(10 ** (close - dot - 1))  # = float("secs.frac")
    nid = hsh - sp2 - 1
    ids = hexes.astype(np.int64) @ (16 ** np.arange(nid - 1, -1, -1, dtype=np.int64))
    ok &= ids <= (0x7FF if nid == 3 else 0x1FFFFFFF)
    data = np.zeros((n, 8), np.uint8)
    nb = ndata // 2
    if nb:
        data[:, :nb] = (dat[:, 0::2] << 4) | dat[:, 1::2]
    return ok, ts, ids, data, np.full(n, nb, np.int64), nid == 8


def read_log_arrays(path: str | Path):
    """A candump ``.log``/``.log.gz`` (and its segments) straight into the arrays of
    ``frame_batch.decode_frame_batch``: ``(ids, data[N,8], dlc, timestamps, flags), damage``."""
    import numpy as np

    damage: list[Damage] = []
    parts = list(iter_log_arrays(path, damage))
    if not parts:
        return (np.zeros(0, np.int64), np.zeros((0, 8), np.uint8), np.zeros(0, np.int64),
                np.zeros(0), np.zeros(0, np.uint8)), damage
    arrays = tuple(np.concatenate([q[i] for q in parts]) for i in range(5))
    return arrays, damage


def iter_log_arrays(path: str | Path, damage: list[Damage], chunk_bytes: int = 4 << 20):
    """Fast path for replay: a candump ``.log``/``.log.gz`` (and its segments) as frame arrays
    ``(ids, data[N,8], dlc, timestamps, flags)`` of about ``chunk_bytes`` of text each, in file
    order; damage is appended to ``damage`` as it is found. Same lines accepted and same damage
    as :class:`LogFileReader`: lines of the common shape are parsed all at once with numpy, the
    rest line by line."""
    import numpy as np

    from hydrotwin.adapters.can.frame_batch import FLAG_ERROR, FLAG_EXTENDED, FLAG_FD, FLAG_REMOTE
    if can_format(path) not in ("log", "log.gz"):
        raise UserError(f"{path}: read_log_arrays reads .log / .log.gz only")
    for p in segment_paths(path):
        r = LogFileReader(p)
        r.damage = damage  # shared: damage is seen as soon as it is found
        for first, text, complete in r._text_chunks(chunk_bytes):
            if not complete:
                r._damage(f"{p}:{first}", "truncated last line (no newline)")
                continue
            arr = np.frombuffer(text + b"\n", np.uint8)
            nl = np.flatnonzero(arr == 10)
            starts = np.r_[0, nl[:-1] + 1]
            lengths = nl - starts
            n = len(starts)
            # each line length's lines parsed at once; a chunk of one length (a logger's usual
            # output) is its bytes reshaped into rows, and taken whole where every row passes
            uniform = bool(lengths.min() == lengths.max())
            groups = ([(int(lengths[0]), None)] if uniform
                      else [(int(L), np.flatnonzero(lengths == L)) for L in np.unique(lengths)])
            parsed = []
            for L, sel in groups:
                if L < 10:
                    continue
                rows = arr.reshape(n, L + 1) if sel is None else None
                o, t_, i_, d_, c_, ext = _parse_fixed(arr, starts if sel is None else starts[sel], L, rows)
                if t_ is not None and o.any():
                    parsed.append((sel, o, t_, i_, d_, c_, ext))
            if uniform and parsed and parsed[0][1].all():
                _, _, t_, i_, d_, c_, ext = parsed[0]
                yield i_, d_, c_, t_, np.full(n, FLAG_EXTENDED if ext else 0, np.uint8)
                continue
            ok = np.zeros(n, bool)
            ts = np.zeros(n)
            ids = np.zeros(n, np.int64)
            data = np.zeros((n, 8), np.uint8)
            dlc = np.zeros(n, np.int64)
            fl = np.zeros(n, np.uint8)
            for sel, o, t_, i_, d_, c_, ext in parsed:
                s2 = np.flatnonzero(o) if sel is None else sel[o]
                ok[s2] = True
                ts[s2], ids[s2], data[s2], dlc[s2] = t_[o], i_[o], d_[o], c_[o]
                if ext:
                    fl[s2] = FLAG_EXTENDED
            # everything else, one line at a time: the reader's own line parser and damage
            for k in np.flatnonzero(~ok):
                m = r.parse_line(first + int(k), text[starts[k]:nl[k]])
                if m is None:
                    continue
                d = bytes(m.data or b"")[:8]
                ok[k] = True
                ts[k] = m.timestamp
                ids[k] = m.arbitration_id
                dlc[k] = len(m.data or b"") if not m.is_remote_frame else m.dlc
                fl[k] = ((FLAG_EXTENDED if m.is_extended_id else 0) | (FLAG_REMOTE if m.is_remote_frame else 0)
                         | (FLAG_ERROR if m.is_error_frame else 0) | (FLAG_FD if m.is_fd else 0))
                data[k, :len(d)] = np.frombuffer(d, np.uint8)
            if ok.any():
                yield ids[ok], data[ok], dlc[ok], ts[ok], fl[ok]


def log_span_s(path: str | Path, probe_bytes: int = 65536) -> float | None:
    """Time from the first to the last frame of a plain candump ``.log`` (and its segments),
    read from the two ends only (for a progress bar); None for ``.log.gz`` or if unreadable."""
    segs = segment_paths(path)
    if not segs or can_format(path) != "log":
        return None

    def stamps(p: Path, from_end: bool) -> list[float]:
        with open(p, "rb") as f:
            if from_end:
                f.seek(max(0, f.seek(0, 2) - probe_bytes))
            lines = f.read(probe_bytes).splitlines()
        out = []
        for ln in lines:
            m = _LOG_RE.match(ln.decode("ascii", "replace").strip())
            if m:
                out.append(float(m.group(1)))
        return out

    try:
        head, tail = stamps(segs[0], False), stamps(segs[-1], True)
    except OSError:
        return None
    if not head or not tail:
        return None
    return max(0.0, max(tail) - min(head))
