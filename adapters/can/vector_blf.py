"""Vector BLF (binary logging format), read and written here: the file header, LOG_CONTAINER
objects (zlib or stored) and the CAN objects inside them. No private part of python-can is
used; its public ``can.BLFReader`` is the reference of ``tests/test_vector_formats.py``.

Reading (:class:`BlfObjectParser`) turns into messages what python-can 4.6's BLFReader turns
into messages: CAN_MESSAGE, CAN_MESSAGE2, CAN_FD_MESSAGE, CAN_FD_MESSAGE_64, CAN_ERROR_EXT;
other objects (markers, statistics, ...) are skipped. An object split over two containers is
carried in ``tail`` to the next one.

Writing (:class:`BlfWriter`): CAN_MESSAGE2 (classic), CAN_FD_MESSAGE_64 (FD), CAN_ERROR_EXT
(error frames) objects, v1 object headers with ns times after the file's start, in zlib
containers of at most 128 KiB of objects (an object may continue in the next container, as
Vector's and python-can's writers do). :meth:`BlfWriter.flush` writes the pending objects as a
container and rewrites the file header (object count, sizes, stop time), so a file cut short
after a flush is a complete BLF file up to that flush.
"""

from __future__ import annotations

import datetime
import struct
import time
import zlib
from collections.abc import Iterator
from decimal import Decimal
from typing import BinaryIO

import can
from can.util import channel2int, dlc2len, len2dlc

# signature "LOGG", header size, application id/major/minor/build, binlog major/minor/build/
# patch, file size, uncompressed size, object count, objects read, start and stop SYSTEMTIME
FILE_HEADER = struct.Struct("<4sLBBBBBBBBQQLL8H8H")
FILE_HEADER_SIZE = 144
# signature "LOBJ", header size, header version, object size, object type
OBJ_BASE = struct.Struct("<4sHHLL")
OBJ_V1 = struct.Struct("<LHHQ")     # flags (time unit), client index, object version, time
OBJ_V2 = struct.Struct("<LBxHQ8x")  # flags, time status, object version, time, original time
CONTAINER = struct.Struct("<H6xL4x")  # compression method, uncompressed size
CAN_MSG = struct.Struct("<HBBL8s")    # channel, flags, dlc, id, data
CAN_MSG2_EXTRA = struct.Struct("<LBBH")  # frame length (ns), bit count, reserved
CAN_FD_MSG = struct.Struct("<HBBLLBBB5x64s")  # channel, flags, dlc, id, frame length,
# bit count, FD flags, valid data bytes, data
# channel, dlc, valid bytes, tx count, id, frame length, flags, arbitration and data bit rate
# configuration, BRS and CRC delimiter offsets, bit count, direction, ext data offset, crc
CAN_FD_MSG64 = struct.Struct("<BBBBLLLLLLLHBBL")
# channel, length, flags, ecc, position, dlc, frame length, id, ext flags, data
CAN_ERROR_EXT_STRUCT = struct.Struct("<HHLBBBxLLH2x8s")

CAN_MESSAGE, LOG_CONTAINER, CAN_ERROR_EXT, CAN_MESSAGE2 = 1, 10, 73, 86
CAN_FD_MESSAGE, CAN_FD_MESSAGE_64 = 100, 101
NO_COMPRESSION, ZLIB_DEFLATE = 0, 2
CAN_MSG_EXT = 0x80000000
REMOTE_FLAG, DIR_TX = 0x80, 0x1                  # CAN_MESSAGE(2) flags
FD_EDL, FD_BRS, FD_ESI = 0x1, 0x2, 0x4           # CAN_FD_MESSAGE fd flags
FD64_RTR, FD64_EDL, FD64_BRS, FD64_ESI = 0x10, 0x1000, 0x2000, 0x4000  # CAN_FD_MESSAGE_64
TIME_TEN_MICS, TIME_ONE_NANS = 1, 2
_TWO53 = 1 << 53


class BlfParseError(ValueError):
    """A BLF structure that is not what the format says."""


def timestamp_to_systemtime(ts: float | None) -> tuple[int, ...]:
    """SYSTEMTIME (UTC, ms) of a POSIX time; zeros for None or a time before 1990 (not POSIX)."""
    if ts is None or ts < 631152000:
        return (0,) * 8
    t = datetime.datetime.fromtimestamp(round(ts, 3), tz=datetime.timezone.utc)
    return (t.year, t.month, t.isoweekday() % 7, t.day, t.hour, t.minute, t.second,
            t.microsecond // 1000)


def systemtime_to_timestamp(st) -> float:
    """POSIX time of a SYSTEMTIME (year, month, weekday, day, h, min, s, ms); 0 if invalid."""
    try:
        return datetime.datetime(st[0], st[1], st[3], st[4], st[5], st[6], st[7] * 1000,
                                 tzinfo=datetime.timezone.utc).timestamp()
    except ValueError:
        return 0.0


def read_file_header(f: BinaryIO) -> float:
    """Read the file header of ``f`` (left after it); the start time it gives. BlfParseError
    or struct.error (too short) if it is no BLF header."""
    head = f.read(FILE_HEADER.size)
    h = FILE_HEADER.unpack(head)
    if h[0] != b"LOGG":
        raise BlfParseError("Unexpected file format")
    f.read(max(0, h[1] - FILE_HEADER.size))
    return systemtime_to_timestamp(h[14:22])


def _seconds(ticks: int, unit_flags: int) -> float:
    # = float(Decimal(ticks) * 1e-9 (or 1e-5)), as python-can computes it: one correctly
    # rounded division is the same float while ticks is exact in a double
    if ticks < _TWO53:
        return ticks / 1e5 if unit_flags == TIME_TEN_MICS else ticks / 1e9
    return float(Decimal(ticks) * (Decimal("1e-5") if unit_flags == TIME_TEN_MICS else Decimal("1e-9")))


class BlfObjectParser:
    """The CAN objects of a file's containers, in order; ``tail`` holds the start of an object
    that continues in the next container (non-empty at the end: the last object is cut)."""

    def __init__(self, start_timestamp: float) -> None:
        self.start_timestamp = start_timestamp
        self.tail = b""

    def parse_container(self, data: bytes) -> Iterator[can.Message]:
        """Messages of the objects complete in ``tail + data``; BlfParseError where no object
        header follows (the messages before it are given first)."""
        if self.tail:
            data = self.tail + data
        self._pos = 0
        try:
            yield from self._objects(data)
        finally:
            self.tail = data[self._pos:]

    def _objects(self, data: bytes) -> Iterator[can.Message]:
        # globals as locals: this loop runs once per frame
        Message = can.Message
        base_unpack, base_size = OBJ_BASE.unpack_from, OBJ_BASE.size
        v1_unpack, v1_size = OBJ_V1.unpack_from, OBJ_V1.size
        msg_unpack = CAN_MSG.unpack_from
        classic = (CAN_MESSAGE, CAN_MESSAGE2)
        seconds = _seconds
        start = self.start_timestamp
        end = len(data)
        pos = 0
        while True:
            self._pos = pos
            i = data.find(b"LOBJ", pos, pos + 8)  # objects are padded to 4 bytes
            if i < 0:
                if pos + 8 > end:
                    return  # the rest (if any) continues in the next container
                raise BlfParseError("Could not find next object")
            pos = i
            if pos + base_size > end:
                return
            _, header_size, version, obj_size, obj_type = base_unpack(data, pos)
            next_pos = pos + obj_size
            if next_pos > end:
                return  # this object continues in the next container
            p = pos + base_size
            try:
                if version == 1:
                    flags, _, _, ticks = v1_unpack(data, p)
                    p += v1_size
                elif version == 2:
                    flags, _, _, ticks = OBJ_V2.unpack_from(data, p)
                    p += OBJ_V2.size
                else:  # unknown header version: skipped (python-can warns and skips)
                    pos = next_pos
                    continue
                if obj_type in classic:
                    channel, fl, dlc, can_id, raw = msg_unpack(data, p)
                    ts = ticks / 1e9 if flags == TIME_ONE_NANS and ticks < _TWO53 else seconds(ticks, flags)
                    msg = Message(timestamp=ts + start,
                                  arbitration_id=can_id & 0x1FFFFFFF,
                                  is_extended_id=bool(can_id & CAN_MSG_EXT),
                                  is_remote_frame=bool(fl & REMOTE_FLAG), is_rx=not fl & DIR_TX,
                                  dlc=dlc, data=raw[:dlc], channel=channel - 1)
                elif obj_type == CAN_FD_MESSAGE_64:
                    (channel, dlc, valid, _, can_id, _, fd, _, _, _, _, _, direction, ext_off,
                     _) = CAN_FD_MSG64.unpack_from(data, p)
                    # valid bytes may exceed the data present: zero-padded (as CANoe, binlog)
                    n = min(valid, (ext_off or obj_size) - header_size - CAN_FD_MSG64.size)
                    q = p + CAN_FD_MSG64.size
                    msg = Message(timestamp=_seconds(ticks, flags) + start,
                                  arbitration_id=can_id & 0x1FFFFFFF,
                                  is_extended_id=bool(can_id & CAN_MSG_EXT),
                                  is_remote_frame=bool(fd & FD64_RTR), is_fd=bool(fd & FD64_EDL),
                                  is_rx=not direction, bitrate_switch=bool(fd & FD64_BRS),
                                  error_state_indicator=bool(fd & FD64_ESI), dlc=dlc2len(dlc),
                                  data=data[q:q + max(n, 0)].ljust(valid, b"\x00"),
                                  channel=channel - 1)
                elif obj_type == CAN_FD_MESSAGE:
                    channel, fl, dlc, can_id, _, _, fd, valid, raw = CAN_FD_MSG.unpack_from(data, p)
                    msg = Message(timestamp=_seconds(ticks, flags) + start,
                                  arbitration_id=can_id & 0x1FFFFFFF,
                                  is_extended_id=bool(can_id & CAN_MSG_EXT),
                                  is_remote_frame=bool(fl & REMOTE_FLAG), is_fd=bool(fd & FD_EDL),
                                  is_rx=not fl & DIR_TX, bitrate_switch=bool(fd & FD_BRS),
                                  error_state_indicator=bool(fd & FD_ESI), dlc=dlc2len(dlc),
                                  data=raw[:valid], channel=channel - 1)
                elif obj_type == CAN_ERROR_EXT:
                    m = CAN_ERROR_EXT_STRUCT.unpack_from(data, p)
                    dlc, can_id = m[5], m[7]
                    msg = Message(timestamp=_seconds(ticks, flags) + start, is_error_frame=True,
                                  is_extended_id=bool(can_id & CAN_MSG_EXT),
                                  arbitration_id=can_id & 0x1FFFFFFF, dlc=dlc,
                                  data=m[9][:dlc], channel=m[0] - 1)
                else:  # not a CAN frame: skipped
                    pos = next_pos
                    continue
            except struct.error:
                # an object whose fields run past the data: kept as tail, as python-can does
                return
            yield msg
            pos = next_pos


class BlfWriter:
    """Write ``can.Message``s to a binary file object as BLF; :meth:`flush` makes what was
    written so far a complete file; :meth:`stop` flushes and closes the file."""

    max_container_size = 128 * 1024
    application_id = 5  # python-can's id: Vector tools show the writer as python-can

    def __init__(self, file: BinaryIO, channel: int = 1, compression_level: int = -1) -> None:
        self.file = file
        self.channel = channel
        self.compression_level = compression_level
        self._buffer: list[bytes] = []
        self._buffered = 0
        self.object_count = 0
        self.uncompressed_size = FILE_HEADER_SIZE
        self.start_timestamp: float | None = None
        self.stop_timestamp: float | None = None
        self._write_header(FILE_HEADER_SIZE)

    def _write_header(self, filesize: int) -> None:
        self.file.write(FILE_HEADER.pack(
            b"LOGG", FILE_HEADER_SIZE, self.application_id, 0, 0, 0, 2, 6, 8, 1, filesize,
            self.uncompressed_size, self.object_count, 0,
            *timestamp_to_systemtime(self.start_timestamp),
            *timestamp_to_systemtime(self.stop_timestamp)))
        self.file.write(b"\x00" * (FILE_HEADER_SIZE - FILE_HEADER.size))

    def on_message_received(self, msg: can.Message) -> None:
        channel = channel2int(msg.channel)
        channel = self.channel if channel is None else channel + 1  # BLF channels start at 1
        arb_id = msg.arbitration_id | (CAN_MSG_EXT if msg.is_extended_id else 0)
        raw = bytes(msg.data or b"")
        if msg.is_error_frame:
            payload = CAN_ERROR_EXT_STRUCT.pack(channel, 0, 0, 0, 0, len2dlc(msg.dlc), 0, arb_id, 0, raw)
            self._add(CAN_ERROR_EXT, payload, msg.timestamp)
        elif msg.is_fd:
            fd = FD64_EDL | (FD64_BRS if msg.bitrate_switch else 0) \
                | (FD64_ESI if msg.error_state_indicator else 0) | (FD64_RTR if msg.is_remote_frame else 0)
            payload = CAN_FD_MSG64.pack(channel, len2dlc(msg.dlc), len(raw), 0, arb_id, 0, fd,
                                        0, 0, 0, 0, 0, 0 if msg.is_rx else 1, 0, 0) + raw
            self._add(CAN_FD_MESSAGE_64, payload, msg.timestamp)
        else:
            fl = (REMOTE_FLAG if msg.is_remote_frame else 0) | (0 if msg.is_rx else DIR_TX)
            payload = CAN_MSG.pack(channel, fl, msg.dlc, arb_id, raw) + CAN_MSG2_EXTRA.pack(0, 0, 0, 0)
            self._add(CAN_MESSAGE2, payload, msg.timestamp)

    def _add(self, obj_type: int, payload: bytes, timestamp: float | None) -> None:
        if timestamp is None:
            timestamp = self.stop_timestamp or time.time()
        if self.start_timestamp is None:
            # the header holds the start to the ms: object times count from there
            self.start_timestamp = int(timestamp * 1000) / 1000
        self.stop_timestamp = timestamp
        ticks = max(int((timestamp - self.start_timestamp) * 1e9), 0)
        header_size = OBJ_BASE.size + OBJ_V1.size
        size = header_size + len(payload)
        pad = -size % 4
        self._buffer.append(OBJ_BASE.pack(b"LOBJ", header_size, 1, size, obj_type)
                            + OBJ_V1.pack(TIME_ONE_NANS, 0, 0, ticks) + payload + b"\x00" * pad)
        self._buffered += size + pad
        self.object_count += 1
        if self._buffered >= self.max_container_size:
            self._write_containers(whole_only=True)

    def _write_containers(self, whole_only: bool) -> None:
        """Write the buffer as containers of ``max_container_size`` (and the rest, unless
        ``whole_only``)."""
        buf = b"".join(self._buffer)
        n = self.max_container_size
        cut = len(buf) - len(buf) % n if whole_only else len(buf)
        for i in range(0, cut, n):
            chunk = buf[i:i + n]
            if self.compression_level:
                body, method = zlib.compress(chunk, self.compression_level), ZLIB_DEFLATE
            else:
                body, method = chunk, NO_COMPRESSION
            size = OBJ_BASE.size + CONTAINER.size + len(body)
            self.file.write(OBJ_BASE.pack(b"LOBJ", OBJ_BASE.size, 1, size, LOG_CONTAINER)
                            + CONTAINER.pack(method, len(chunk)) + body + b"\x00" * (size % 4))
            self.uncompressed_size += OBJ_BASE.size + CONTAINER.size + len(chunk)
        rest = buf[cut:]
        self._buffer = [rest] if rest else []
        self._buffered = len(rest)

    def file_size(self) -> int:
        """Bytes written plus those buffered (an estimate for size rotation)."""
        return self.file.tell() + self._buffered

    def flush(self) -> None:
        """Write every pending object and rewrite the header: the file is whole up to here."""
        if self.file.closed:
            return
        self._write_containers(whole_only=False)
        if self.file.seekable():
            end = self.file.tell()
            self.file.seek(0)
            self._write_header(end)
            self.file.seek(end)
        self.file.flush()

    def stop(self) -> None:
        """Flush and close the file."""
        self.flush()
        self.file.close()
