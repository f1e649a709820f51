"""Session defaults are safe and local: no scouting, listen only on loopback; user files warned."""

import json
import os
from pathlib import Path

import pytest
import zenoh

from hydrotwin.adapters.errors import UserError
from hydrotwin.adapters.zenoh.session import (
    SessionOptions, is_loopback_endpoint, open_session, unsafe_settings, zenoh_config,
)


def cfg_get(cfg, key):
    return json.loads(cfg.get_json(key))


def test_default_config_is_local_only():
    warnings = []
    cfg = zenoh_config(SessionOptions(), warn=warnings.append)
    assert cfg_get(cfg, "mode") == "peer"
    assert cfg_get(cfg, "scouting/multicast/enabled") is False
    assert cfg_get(cfg, "scouting/multicast/listen") is False
    assert cfg_get(cfg, "scouting/gossip/enabled") is False
    assert cfg_get(cfg, "listen/endpoints") == ["tcp/127.0.0.1:0"]
    assert cfg_get(cfg, "connect/endpoints") == []
    assert warnings == []
    # and zenoh's own default would not be: that is why we override it
    assert len(unsafe_settings(zenoh.Config())) == 3


def _inet_sockets(pid: int) -> list[tuple[str, str]]:
    """(proto, local address hex) of the inet sockets open in process ``pid``."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            link = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if link.startswith("socket:["):
            inodes.add(link[8:-1])
    out = []
    for proto in ("tcp", "tcp6", "udp", "udp6"):
        for line in Path(f"/proc/net/{proto}").read_text().splitlines()[1:]:
            f = line.split()
            if f[9] in inodes:
                out.append((proto, f[1]))
    return out


@pytest.mark.skipif(not Path("/proc/net/tcp").exists(), reason="needs Linux /proc")
def test_default_session_opens_only_loopback_sockets():
    before = set(_inet_sockets(os.getpid()))
    with open_session(SessionOptions()) as s:
        assert not s.is_closed()
        new = set(_inet_sockets(os.getpid())) - before
    assert new, "the session should listen on something"
    for proto, local in new:
        host = local.split(":")[0]
        if proto.endswith("6"):
            assert host == "00000000000000000000000001000000", (proto, local)  # ::1
        else:
            assert host == "0100007F", (proto, local)  # 127.0.0.1 (little-endian hex)
    assert not any(p.startswith("udp") for p, _ in new), "no UDP (multicast scouting) socket"


def test_client_mode_listens_nowhere():
    cfg = zenoh_config(SessionOptions(mode="client", connect=("tcp/127.0.0.1:7447",)))
    assert cfg_get(cfg, "mode") == "client"
    assert cfg_get(cfg, "listen/endpoints") == []
    assert cfg_get(cfg, "connect/endpoints") == ["tcp/127.0.0.1:7447"]


def test_user_file_unset_keys_get_safe_defaults(tmp_path):
    p = tmp_path / "z.json5"
    p.write_text("{ // a comment, JSON5\n mode: 'peer', }\n")
    warnings = []
    cfg = zenoh_config(SessionOptions(config_file=str(p)), warn=warnings.append)
    assert cfg_get(cfg, "scouting/multicast/enabled") is False
    assert cfg_get(cfg, "scouting/gossip/enabled") is False
    assert cfg_get(cfg, "listen/endpoints") == ["tcp/127.0.0.1:0"]
    assert warnings == []


def test_user_file_enabling_multicast_and_wildcard_listen_warns(tmp_path):
    p = tmp_path / "z.json5"
    p.write_text('{ scouting: { multicast: { enabled: true } }, '
                 'listen: { endpoints: ["tcp/0.0.0.0:7447"] } }')
    warnings = []
    cfg = zenoh_config(SessionOptions(config_file=str(p)), warn=warnings.append)
    assert cfg_get(cfg, "scouting/multicast/enabled") is True  # the user's choice stays
    assert cfg_get(cfg, "listen/endpoints") == ["tcp/0.0.0.0:7447"]
    assert len(warnings) == 2 and all("\n" not in w for w in warnings)
    assert "multicast" in warnings[0] and "0.0.0.0" in warnings[1]


def test_user_file_warning_goes_to_stderr_in_one_line(tmp_path, capsys):
    p = tmp_path / "z.json5"
    p.write_text('{ listen: { endpoints: ["tcp/[::]:0"] } }')
    zenoh_config(SessionOptions(config_file=str(p)))
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "beyond loopback" in err


def test_options_override_file(tmp_path):
    p = tmp_path / "z.json5"
    p.write_text('{ listen: { endpoints: ["tcp/0.0.0.0:7447"] } }')
    cfg = zenoh_config(SessionOptions(config_file=str(p), listen=("tcp/127.0.0.1:7448",)),
                       warn=lambda _: None)
    assert cfg_get(cfg, "listen/endpoints") == ["tcp/127.0.0.1:7448"]


@pytest.mark.parametrize("text", ["{bad", "{ foo: 1 }", "{ mode: 'banana' }"])
def test_bad_user_file_is_one_line_error(tmp_path, text):
    p = tmp_path / "z.json5"
    p.write_text(text)
    with pytest.raises(UserError) as exc:
        zenoh_config(SessionOptions(config_file=str(p)))
    assert str(p) in str(exc.value) and "\n" not in str(exc.value)


def test_missing_user_file(tmp_path):
    with pytest.raises(UserError, match="not found"):
        zenoh_config(SessionOptions(config_file=str(tmp_path / "nope.json5")))


@pytest.mark.parametrize("opts", [SessionOptions(mode="banana"),
                                  SessionOptions(listen=("127.0.0.1:7447",)),
                                  SessionOptions(connect=("tcp/ 1",))])
def test_bad_options(opts):
    with pytest.raises(UserError):
        zenoh_config(opts)


def test_loopback_endpoint_check():
    assert is_loopback_endpoint("tcp/127.0.0.1:7447")
    assert is_loopback_endpoint("tcp/[::1]:0")
    assert is_loopback_endpoint("udp/localhost:7447")
    assert not is_loopback_endpoint("tcp/0.0.0.0:7447")
    assert not is_loopback_endpoint("tcp/[::]:0")
    assert not is_loopback_endpoint("tcp/192.168.1.2:7447")


def test_connect_beyond_loopback_warns():
    warnings = []
    zenoh_config(SessionOptions(mode="client", connect=("tcp/10.0.0.5:7447",)),
                 warn=warnings.append)
    assert warnings == ["Zenoh connects beyond loopback to tcp/10.0.0.5:7447"]
