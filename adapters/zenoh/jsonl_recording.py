"""Zenoh telemetry recordings: JSON lines, ``.jsonl`` or ``.jsonl.gz``.

Format ``hydrotwin-zenoh-jsonl`` version 1, ASCII (non-ASCII as \\uXXXX), one JSON object per line, ``\\n`` ends each:

  line 1, header: ``{"format":"hydrotwin-zenoh-jsonl","version":1,"created":<Unix s>,
                    "created_utc":"2025-...Z","segment":<0,1,..>, ...caller's extra fields}``
  then one line per received message:
      ``{"rt":<receive time, Unix s>,"key":"<zenoh key>","payload":"<payload as text>"}``
  or, if the payload bytes are not UTF-8, ``"payload_b64":"<base64>"`` instead of ``payload``.

The payload is stored as a JSON *string*, so the bytes come back exactly (``payload.encode()``),
whatever they were (bad JSON included: a replay meets the same rejects as the live run).

Writing: :class:`JsonlRecordingWriter` flushes every ``flush_interval_s`` (0.5 s) from a
background thread (gzip: ``Z_SYNC_FLUSH``, so the compressed stream is decodable up to there);
a crash or ``kill -9`` loses at most the last second. Rotation by size and/or time starts a new
segment ``<stem>.001.jsonl[.gz]``, ``.002``, ... each with its own header.

Reading: :class:`JsonlRecordingReader` yields ``ZenohRecord``s up to damage and reports each
damaged place in ``damage`` (``file:line`` for lines, ``file@offset`` where gzip decompression
failed): an empty file, a wrong-format first line, garbage or binary lines (skipped, reading goes
on), a truncated last line, a truncated or corrupt gzip stream (reading stops there).
"""

from __future__ import annotations

import base64
import binascii
import gzip
import json
import math
import os
import threading
import time
import zlib
from collections.abc import Iterator
from datetime import datetime, timezone
from pathlib import Path

from hydrotwin.adapters import recording_base
from hydrotwin.adapters.errors import UserError, open_input
from hydrotwin.adapters.recording_base import Damage, ZenohRecord

FORMAT = "hydrotwin-zenoh-jsonl"
VERSION = 1
MAX_LINE_BYTES = 64 * 1024 * 1024  # 4 MiB payload escaped as \\uXXXX fits many times over
_CHUNK = 64 * 1024


def _suffix(path: Path) -> str:
    name = path.name.lower()
    if name.endswith(".jsonl.gz"):
        return ".jsonl.gz"
    if name.endswith(".jsonl"):
        return ".jsonl"
    raise UserError(f"{path}: not a .jsonl or .jsonl.gz path")


def segment_path(path: str | Path, n: int) -> Path:
    """Segment ``n`` of a rotated recording: 0 is ``path`` itself, then ``<stem>.001<suffix>``."""
    return recording_base.segment_path(path, n, _suffix(Path(path)))


def segment_paths(path: str | Path) -> list[Path]:
    """``path`` and its rotated segments that exist, in order (stops at the first gap)."""
    return recording_base.segment_paths(path, _suffix(Path(path)))


def _record_line(rt: float, key: str, payload: bytes) -> bytes:
    rec: dict = {"rt": round(float(rt), 6), "key": key}
    try:
        rec["payload"] = bytes(payload).decode("utf-8")
    except UnicodeDecodeError:
        rec["payload_b64"] = base64.b64encode(bytes(payload)).decode("ascii")
    # ASCII only (\uXXXX escapes): no U+2028 or other character a line splitter could cut on
    return json.dumps(rec, separators=(",", ":"), allow_nan=False).encode("ascii") + b"\n"


class JsonlRecordingWriter:
    """Write ZenohRecords to ``path`` (.jsonl / .jsonl.gz); thread-safe; use as a context manager.

    ``rotate_bytes`` / ``rotate_s``: start a new segment after that many (uncompressed) bytes or
    seconds. ``overwrite=False`` refuses an existing file. ``header`` adds fields to each header.
    """

    def __init__(self, path: str | Path, *, header: dict | None = None,
                 rotate_bytes: int | None = None, rotate_s: float | None = None,
                 flush_interval_s: float = 0.5, overwrite: bool = False,
                 fsync: bool = False) -> None:
        self.path = Path(path)
        self.gz = _suffix(self.path) == ".jsonl.gz"
        self.header_extra = dict(header or {})
        self.rotate_bytes = rotate_bytes
        self.rotate_s = rotate_s
        self.flush_interval_s = flush_interval_s
        self.overwrite = overwrite
        self.fsync = fsync
        self.segment = -1
        self.paths: list[Path] = []
        self.records = 0
        self._lock = threading.Lock()
        self._raw = None
        self._out = None
        self._dirty = False
        self._closed = False
        self._open_next()
        self._stop = threading.Event()
        self._flusher = threading.Thread(target=self._flush_loop, name="jsonl-flush", daemon=True)
        self._flusher.start()

    def _open_next(self) -> None:
        self._close_file()
        self.segment += 1
        p = segment_path(self.path, self.segment)
        try:
            raw = open(p, "wb" if self.overwrite else "xb")
        except FileExistsError:
            raise UserError(f"{p}: exists (choose another name, or pass --overwrite)") from None
        except OSError as exc:
            raise UserError(f"{p}: cannot write: {exc.strerror}") from None
        self._raw = raw
        self._out = gzip.GzipFile(filename=p.name, mode="wb", fileobj=raw) if self.gz else raw
        self.paths.append(p)
        self._seg_bytes = 0
        self._seg_start = time.monotonic()
        now = time.time()
        head = {"format": FORMAT, "version": VERSION, "created": round(now, 6),
                "created_utc": datetime.fromtimestamp(now, timezone.utc)
                .strftime("%Y-%m-%dT%H:%M:%S.%fZ"),
                "segment": self.segment, **self.header_extra}
        self._write_bytes(json.dumps(head, separators=(",", ":"), allow_nan=False)
                          .encode("utf-8") + b"\n")
        self._flush_locked()

    def _write_bytes(self, data: bytes) -> None:
        self._out.write(data)
        self._seg_bytes += len(data)
        self._dirty = True

    def write(self, record: ZenohRecord) -> None:
        self.write_raw(record.rt, record.key, record.payload)

    def write_raw(self, rt: float, key: str, payload: bytes) -> None:
        if not math.isfinite(rt):
            raise ValueError("receive time must be finite")
        line = _record_line(rt, key, payload)
        with self._lock:
            if self._closed:
                raise ValueError("write to a closed recording")
            if self._seg_bytes > 0 and self._due_rotation():
                self._open_next()
            self._write_bytes(line)
            self.records += 1

    def _due_rotation(self) -> bool:
        if self.rotate_bytes is not None and self._seg_bytes >= self.rotate_bytes:
            return True
        return self.rotate_s is not None and time.monotonic() - self._seg_start >= self.rotate_s

    def _flush_locked(self) -> None:
        if self._out is None:
            return
        if self.gz:
            self._out.flush(zlib.Z_SYNC_FLUSH)  # also flushes the file object
        else:
            self._out.flush()
        if self.fsync:
            os.fsync(self._raw.fileno())
        self._dirty = False

    def flush(self) -> None:
        with self._lock:
            self._flush_locked()

    def _flush_loop(self) -> None:
        while not self._stop.wait(self.flush_interval_s):
            with self._lock:
                if self._dirty and not self._closed:
                    try:
                        self._flush_locked()
                    except (OSError, ValueError):
                        pass  # reported by the next write or close

    def _close_file(self) -> None:
        if self._out is None:
            return
        if self.gz:
            self._out.close()  # writes the gzip trailer; does not close fileobj
        self._raw.close()
        self._out = self._raw = None

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._close_file()
        self._stop.set()
        if threading.current_thread() is not self._flusher:
            self._flusher.join(timeout=5)

    def __enter__(self) -> JsonlRecordingWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class JsonlRecordingReader:
    """Iterate the ZenohRecords of one .jsonl / .jsonl.gz file; ``damage`` lists what was wrong.

    ``header`` holds the header object once iteration has started. Iterate once.
    """

    def __init__(self, path: str | Path, *, max_line_bytes: int = MAX_LINE_BYTES) -> None:
        self.path = Path(path)
        self.gz = self.path.name.lower().endswith(".gz")
        self.max_line_bytes = max_line_bytes
        self.damage: list[Damage] = []
        self.header: dict | None = None
        self.records = 0
        self.lines = 0

    def _damage(self, where: str, reason: str) -> None:
        self.damage.append(Damage(where, reason))

    # -- bytes -> lines (with line numbers), stopping at undecodable gzip data
    def _chunks(self, f) -> Iterator[bytes]:
        if not self.gz:
            while chunk := f.read(_CHUNK):
                yield chunk
            return
        d = zlib.decompressobj(wbits=31)
        offset = 0  # compressed bytes consumed so far
        in_member = False  # bytes of the current gzip member were fed
        while chunk := f.read(_CHUNK):
            data = chunk
            while data:
                before = d.copy()
                try:
                    out = d.decompress(data)
                except zlib.error as exc:
                    i = self._locate_error(before, data)
                    try:
                        out = before.decompress(data[:i])  # what came before the bad byte
                    except zlib.error:
                        out = b""
                    if out:
                        yield out
                    bad = offset + i
                    self._damage(f"{self.path}@{bad}", f"gzip data corrupt ({exc}); "
                                 "reading stopped there")
                    return
                in_member = True
                if out:
                    yield out
                if d.eof:
                    offset += len(data) - len(d.unused_data)
                    data = d.unused_data
                    if data:  # another gzip member follows (concatenated .gz)
                        d = zlib.decompressobj(wbits=31)
                        in_member = False
                else:
                    offset += len(data)
                    data = b""
        if offset == 0:
            self._damage(f"{self.path}@0", "empty file (no gzip data)")
        elif in_member and not d.eof:
            tail = d.flush()
            if tail:
                yield tail
            self._damage(f"{self.path}@{offset}", "gzip stream truncated (no end marker): "
                         "writer killed or file cut; read up to there")

    @staticmethod
    def _locate_error(d, data: bytes) -> int:
        """Index in ``data`` of the byte where ``d`` (a copy from before) fails."""
        lo, hi = 0, len(data)
        # binary search on prefixes: a prefix that decompresses without error is fine
        while hi - lo > 1:
            mid = (lo + hi) // 2
            try:
                d.copy().decompress(data[:mid])
                lo = mid
            except zlib.error:
                hi = mid
        return lo

    def _lines(self) -> Iterator[tuple[int, bytes, bool]]:
        """(line number, line without newline, complete?)"""
        f = open_input(self.path, "recording")
        with f:
            buf = bytearray()
            n = 0
            skipping = False
            for chunk in self._chunks(f):
                buf += chunk
                while True:
                    i = buf.find(b"\n")
                    if i < 0:
                        if len(buf) > self.max_line_bytes and not skipping:
                            n += 1
                            self._damage(f"{self.path}:{n}",
                                         f"line longer than {self.max_line_bytes} bytes; skipped")
                            skipping = True
                        if skipping:
                            buf.clear()
                        break
                    line = bytes(buf[:i])
                    del buf[: i + 1]
                    if skipping:
                        skipping = False
                        continue
                    n += 1
                    if len(line) > self.max_line_bytes:
                        self._damage(f"{self.path}:{n}",
                                     f"line longer than {self.max_line_bytes} bytes; skipped")
                        continue
                    yield n, line, True
            if buf and not skipping:
                n += 1
                yield n, bytes(buf), False
            self.lines = n

    def __iter__(self) -> Iterator[ZenohRecord]:
        where = lambda n: f"{self.path}:{n}"  # noqa: E731
        seen_any = False
        for n, line, complete in self._lines():
            seen_any = True
            if n == 1:
                if not self._check_header(line, complete):
                    return
                continue
            if not line.strip():
                self._damage(where(n), "empty line")
                continue
            rec, why = _parse_record(line)
            if rec is None:
                if not complete:
                    why = "truncated last line (writer killed or file cut)"
                self._damage(where(n), why)
                continue
            self.records += 1
            yield rec
        if not seen_any and not self.damage:
            self._damage(where(1), "empty file (no header line)")

    def _check_header(self, line: bytes, complete: bool) -> bool:
        w = f"{self.path}:1"
        try:
            head = json.loads(line.decode("utf-8"), parse_constant=_no_constant)
        except (UnicodeDecodeError, ValueError, RecursionError):
            head = None
        if not isinstance(head, dict) or head.get("format") != FORMAT:
            got = head.get("format") if isinstance(head, dict) else None
            what = f"format {got!r}" if got is not None else "no hydrotwin header"
            self._damage(w, f"not a {FORMAT} recording ({what}"
                         + ("; truncated" if not complete else "") + "); nothing read")
            return False
        if head.get("version") != VERSION:
            self._damage(w, f"unsupported {FORMAT} version {head.get('version')!r} "
                         f"(this reader knows {VERSION}); nothing read")
            return False
        self.header = head
        return True


def _no_constant(name: str):
    raise ValueError(f"{name} is not JSON")


def _parse_record(line: bytes) -> tuple[ZenohRecord | None, str]:
    try:
        text = line.decode("utf-8")
    except UnicodeDecodeError as exc:
        return None, f"not UTF-8 text (binary noise at byte {exc.start} of the line)"
    try:
        obj = json.loads(text, parse_constant=_no_constant)
    except RecursionError:
        return None, "not a record (nested too deep)"
    except ValueError as exc:
        msg = getattr(exc, "msg", str(exc))
        return None, f"not JSON ({msg})"
    if not isinstance(obj, dict):
        return None, "not a record (not a JSON object)"
    rt, key = obj.get("rt"), obj.get("key")
    if not isinstance(rt, (int, float)) or isinstance(rt, bool) or not math.isfinite(rt):
        return None, "not a record (no numeric 'rt')"
    if not isinstance(key, str) or not key:
        return None, "not a record (no 'key' string)"
    if isinstance(obj.get("payload"), str):
        try:
            payload = obj["payload"].encode("utf-8")
        except UnicodeEncodeError:
            return None, "bad record (payload holds a lone surrogate)"
    elif isinstance(obj.get("payload_b64"), str):
        try:
            payload = base64.b64decode(obj["payload_b64"], validate=True)
        except (binascii.Error, ValueError):
            return None, "bad record (payload_b64 is not base64)"
    else:
        return None, "not a record (no 'payload' or 'payload_b64' string)"
    return ZenohRecord(float(rt), key, payload), ""


def read_recording(path: str | Path) -> tuple[list[ZenohRecord], list[Damage]]:
    """All records of ``path`` and its rotated segments, and the damage met."""
    records: list[ZenohRecord] = []
    damage: list[Damage] = []
    for p in segment_paths(path):
        r = JsonlRecordingReader(p)
        records.extend(r)
        damage.extend(r.damage)
    return records, damage
