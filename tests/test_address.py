"""The one address syntax: can:<interface>:<channel>, zenoh:<key>, recording file paths."""

import dataclasses

import pytest
import zenoh

from hydrotwin.adapters.address import Address, check_key_expr, file_format, parse_address
from hydrotwin.adapters.errors import UserError


@pytest.mark.parametrize("text,interface,channel", [
    ("can:socketcan:vcan0", "socketcan", "vcan0"),
    ("can:virtual:bench", "virtual", "bench"),
    ("can:udp_multicast:239.74.163.2", "udp_multicast", "239.74.163.2"),
    ("can:udp_multicast:ff15:7079:7468:6f6e:6465:6d6f:6d63:6173", "udp_multicast",
     "ff15:7079:7468:6f6e:6465:6d6f:6d63:6173"),
    ("CAN:virtual:x", "virtual", "x"),
])
def test_can(text, interface, channel):
    a = parse_address(text)
    assert a == Address(kind="can", interface=interface, channel=channel)
    assert a.carries == "can"
    assert parse_address(str(a)) == a


@pytest.mark.parametrize("text", ["zenoh:hydraulics/**/telemetry", "zenoh:hydraulics/m1/boom/telemetry",
                                  "zenoh:hydraulics/*/*/telemetry", "zenoh:a/b$*c/d", "zenoh:**"])
def test_zenoh(text):
    a = parse_address(text)
    assert a.kind == "zenoh" and a.key_expr == text[6:] and a.carries == "zenoh"
    assert str(zenoh.KeyExpr(a.key_expr)) == a.key_expr  # zenoh agrees it is canonical
    assert parse_address(str(a)) == a


@pytest.mark.parametrize("key", ["", "/a", "a/", "a//b", "a/b c", "a/**/**", "a/**/*", "a/#/b",
                                 "a/?/b", "a/b*/c", "a/$/b"])
def test_bad_zenoh_keys_are_refused_like_zenoh_does(key):
    with pytest.raises(UserError):
        check_key_expr(key)
    if key and " " not in key:
        with pytest.raises(zenoh.ZError):
            zenoh.KeyExpr(key)


@pytest.mark.parametrize("text,fmt,carries", [
    ("run.log", "log", "can"), ("recordings/run.log.gz", "log.gz", "can"),
    ("/abs/x.asc", "asc", "can"), ("x.BLF", "blf", "can"), ("a/b/c.mf4", "mf4", "can"),
    ("t.jsonl", "jsonl", "zenoh"), ("t.jsonl.gz", "jsonl.gz", "zenoh"),
    ("C:\\runs\\a.log", "log", "can"), ("c:/runs/a.jsonl", "jsonl", "zenoh"),
    ("./odd:name.log", "log", "can"), ("dir/odd:name.jsonl", "jsonl", "zenoh"),
    ("..\\up.asc", "asc", "can"),
])
def test_files(text, fmt, carries):
    a = parse_address(text)
    assert a.kind == "file" and a.path == text and a.fmt == fmt and a.carries == carries
    assert a.interface == a.channel == a.key_expr == ""


def test_file_scheme_for_names_that_look_like_schemes():
    a = parse_address("file:odd:name.log")
    assert a == Address(kind="file", path="odd:name.log", fmt="log")


@pytest.mark.parametrize("text,words", [
    ("foo:bar", "unknown scheme 'foo'"),
    ("http://x/y.log", "unknown scheme 'http'"),
    ("can:socketcan", "expected can:<interface>:<channel>"),
    ("can::vcan0", "expected can:<interface>:<channel>"),
    ("can:socketcan:", "expected can:<interface>:<channel>"),
    ("can:Sock-et:vcan0", "bad python-can interface"),
    ("zenoh:", "empty Zenoh key"),
    ("zenoh:a//b", "'//'"),
    ("run.txt", "unknown recording suffix"),
    ("run", "unknown recording suffix"),
    (".log", "unknown recording suffix"),
    ("", "empty address"),
    ("   ", "empty address"),
])
def test_errors_are_one_line(text, words):
    with pytest.raises(UserError) as exc:
        parse_address(text)
    msg = str(exc.value)
    assert words in msg and "\n" not in msg


def test_suffix_precedence():
    assert file_format("a.log.gz") == "log.gz"
    assert file_format("a.jsonl.gz") == "jsonl.gz"
    assert file_format("a.gz") is None


def test_address_is_frozen():
    a = parse_address("can:virtual:x")
    with pytest.raises(dataclasses.FrozenInstanceError):
        a.channel = "y"
