"""The python-can internals ``adapters/can/recordings.py`` still leans on (issue 12 part 7 is
not finished: BLFWriter has no public flush, ASCReader no public per-line parser, BLFReader no
public per-container parser). A python-can release that renames one fails here, by name,
instead of as an AttributeError in the middle of a recording."""

import io

import can
import pytest
from can.io.asc import ASCReader
from can.io.blf import BLFReader, BLFWriter


def test_blf_writer_internals():
    w = BLFWriter(io.BytesIO())
    try:
        assert isinstance(w._buffer_size, int) and callable(w._flush)
    finally:
        w.stop()


@pytest.mark.parametrize("name", ["_datetime_to_timestamp", "_process_fd_can_frame",
                                  "_process_classic_can_frame"])
def test_asc_reader_internals(name):
    assert callable(getattr(ASCReader(io.StringIO(""), relative_timestamp=False), name))


def test_asc_reader_parses_one_classic_line_as_we_call_it():
    rd = ASCReader(io.StringIO(""), relative_timestamp=False)
    rd.base, rd.timestamps_format, rd.internal_events_logged = "hex", "absolute", True
    msg = rd._process_classic_can_frame("181             Rx   d 8 01 02 03 04 05 06 07 08",
                                        {"timestamp": 1.5, "channel": 0})
    assert isinstance(msg, can.Message) and msg.arbitration_id == 0x181
    assert bytes(msg.data) == bytes(range(1, 9)) and msg.timestamp == 1.5


def test_blf_reader_internals(tmp_path):
    path = tmp_path / "one.blf"
    writer = BLFWriter(str(path))
    writer.on_message_received(can.Message(arbitration_id=0x181, data=bytes(8), is_extended_id=False))
    writer.stop()
    rd = BLFReader(str(path))
    try:
        assert callable(rd._parse_container) and hasattr(rd, "_tail")
        assert [m.arbitration_id for m in rd] == [0x181]
    finally:
        rd.stop()
