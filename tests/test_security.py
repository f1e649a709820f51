"""Security and safe defaults: Zenoh TLS and user/password on loopback, loopback-only listeners,
no evaluation of input, config keys that are never file paths.

The TLS tests make a throw-away CA and certificates with the ``openssl`` CLI (skipped without
it), run a TLS-only Zenoh router from the Python package (``mode="router"``, no zenohd) on
``tls/127.0.0.1:PORT`` and clients that connect to it: data flows with the right CA/credentials;
an untrusted certificate, a plain-tcp client, a client without a certificate under mutual TLS
and a wrong password are refused (the client session does not open).
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hydrotwin.adapters.cli.main import build_parser
from hydrotwin.adapters.errors import UserError
from hydrotwin.adapters.zenoh.session import (SessionOptions, is_loopback_endpoint, open_session,
                                    options_from_args, unsafe_settings, zenoh_config)
from zenoh_util import free_port, wait_until

ROOT = Path(__file__).resolve().parents[1]
OPENSSL = shutil.which("openssl")
needs_openssl = pytest.mark.skipif(OPENSSL is None, reason="openssl CLI not installed")


def _run(*args: str, cwd: Path) -> None:
    subprocess.run([OPENSSL, *args], cwd=cwd, check=True, capture_output=True, timeout=60)


@pytest.fixture(scope="module")
def pki(tmp_path_factory) -> dict[str, Path]:
    """CA, server and client certificates signed by it (SAN 127.0.0.1 and localhost), and a
    self-signed 'rogue' certificate from no CA the others trust."""
    if OPENSSL is None:
        pytest.skip("openssl CLI not installed")
    d = tmp_path_factory.mktemp("pki")
    _run("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "ca.key", "-out", "ca.pem",
         "-days", "2", "-subj", "/CN=hydrotwin-test-ca", cwd=d)
    ext = d / "leaf.ext"
    ext.write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\nbasicConstraints=CA:FALSE\n"
                   "keyUsage=digitalSignature,keyEncipherment\n"
                   "extendedKeyUsage=serverAuth,clientAuth\n")
    for name in ("server", "client"):
        _run("req", "-newkey", "rsa:2048", "-nodes", "-keyout", f"{name}.key", "-out", f"{name}.csr",
             "-subj", f"/CN={name}", cwd=d)
        _run("x509", "-req", "-in", f"{name}.csr", "-CA", "ca.pem", "-CAkey", "ca.key",
             "-CAcreateserial", "-out", f"{name}.pem", "-days", "2", "-extfile", "leaf.ext", cwd=d)
    _run("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", "rogue.key", "-out", "rogue.pem",
         "-days", "2", "-subj", "/CN=rogue", "-addext", "subjectAltName=IP:127.0.0.1", cwd=d)
    users = d / "users.txt"
    users.write_text("twin:correct horse\nbench:battery staple\n")
    good, bad = d / "good.pw", d / "bad.pw"
    good.write_text("correct horse\n")
    bad.write_text("wrong horse\n")
    return {n: d / n for n in ("ca.pem", "server.pem", "server.key", "client.pem", "client.key",
                                "rogue.pem", "rogue.key")} | {"users": users, "good": good, "bad": bad}


def _flows(router: SessionOptions, client: SessionOptions) -> bool:
    """Open the router, then the client; True if a put from the client reaches the router.
    Raises UserError if the client session cannot open (refused)."""
    import zenoh

    with open_session(router) as rs:
        sub = rs.declare_subscriber("hydraulics/**", zenoh.handlers.FifoChannel(64))
        with open_session(client) as cs:
            got: list[bytes] = []

            def arrived() -> bool:
                cs.put("hydraulics/m1/boom/telemetry", b'{"seq":1,"t":0}')
                while (s := sub.try_recv()) is not None:
                    got.append(s.payload.to_bytes())
                return bool(got)

            ok = wait_until(arrived, 5.0)
        sub.undeclare()
    return ok


def _router(pki, port: int, **kw) -> SessionOptions:
    return SessionOptions(mode="router", listen=(f"tls/127.0.0.1:{port}",),
                          tls_root_ca=str(pki["ca.pem"]), tls_cert=str(pki["server.pem"]),
                          tls_key=str(pki["server.key"]), **kw)


def _client(pki, port: int, scheme: str = "tls", **kw) -> SessionOptions:
    kw.setdefault("tls_root_ca", str(pki["ca.pem"]))
    return SessionOptions(mode="client", connect=(f"{scheme}/127.0.0.1:{port}",), **kw)


# ------------------------------------------------------------------ TLS

@needs_openssl
def test_tls_router_and_client_data_flows(pki):
    port = free_port()
    assert _flows(_router(pki, port), _client(pki, port))


@needs_openssl
def test_tls_client_refuses_untrusted_server_certificate(pki):
    port = free_port()
    with pytest.raises(UserError, match="cannot open Zenoh session"):
        _flows(_router(pki, port), _client(pki, port, tls_root_ca=str(pki["rogue.pem"])))


@needs_openssl
def test_tls_only_router_refuses_plain_tcp(pki):
    port = free_port()
    with pytest.raises(UserError, match="cannot open Zenoh session"):
        _flows(_router(pki, port), _client(pki, port, scheme="tcp", tls_root_ca=None))


@needs_openssl
def test_mutual_tls_needs_a_client_certificate_of_the_ca(pki):
    port = free_port()
    router = _router(pki, port, tls_mutual=True)
    with pytest.raises(UserError):
        _flows(router, _client(pki, port))  # no certificate
    with pytest.raises(UserError):
        _flows(router, _client(pki, port, tls_cert=str(pki["rogue.pem"]),
                               tls_key=str(pki["rogue.key"]), tls_mutual=True))
    assert _flows(router, _client(pki, port, tls_cert=str(pki["client.pem"]),
                                  tls_key=str(pki["client.key"]), tls_mutual=True))


# ------------------------------------------------------------------ user/password

@needs_openssl
def test_user_password_over_tls(pki):
    port = free_port()
    router = _router(pki, port, auth_dictionary=str(pki["users"]))
    assert _flows(router, _client(pki, port, user="twin", password_file=str(pki["good"])))
    with pytest.raises(UserError):
        _flows(router, _client(pki, port, user="twin", password_file=str(pki["bad"])))
    with pytest.raises(UserError):
        _flows(router, _client(pki, port))  # no credentials
    with pytest.raises(UserError):
        _flows(router, _client(pki, port, user="mallory", password_file=str(pki["good"])))


def test_user_password_on_plain_loopback_tcp(tmp_path):
    """Authentication does not depend on TLS (but across hosts use both)."""
    users = tmp_path / "users.txt"
    users.write_text("twin:s3cret\n")
    good, bad = tmp_path / "good", tmp_path / "bad"
    good.write_text("s3cret\n")
    bad.write_text("guess\n")
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = SessionOptions(mode="router", listen=(ep,), auth_dictionary=str(users))
    assert _flows(router, SessionOptions(mode="client", connect=(ep,), user="twin",
                                         password_file=str(good)))
    with pytest.raises(UserError):
        _flows(router, SessionOptions(mode="client", connect=(ep,), user="twin",
                                      password_file=str(bad)))


# ------------------------------------------------------------------ options and flags

def _get(cfg, key):
    import json

    return json.loads(cfg.get_json(key))


def test_security_options_set_the_zenoh_keys(tmp_path):
    pem = "-----BEGIN CERTIFICATE-----\nAAAA\n-----END CERTIFICATE-----\n"
    for n in ("ca.pem", "c.pem", "c.key"):
        (tmp_path / n).write_text(pem)
    (tmp_path / "pw").write_text("hunter2\n")
    (tmp_path / "dict").write_text("a:b\n")
    opts = SessionOptions(tls_root_ca=str(tmp_path / "ca.pem"), tls_cert=str(tmp_path / "c.pem"),
                          tls_key=str(tmp_path / "c.key"), tls_mutual=True, user="twin",
                          password_file=str(tmp_path / "pw"), auth_dictionary=str(tmp_path / "dict"))
    cfg = zenoh_config(opts, warn=lambda _l: None)
    tls = "transport/link/tls/"
    assert _get(cfg, tls + "root_ca_certificate") == str(tmp_path / "ca.pem")
    for k in ("listen_certificate", "connect_certificate"):
        assert _get(cfg, tls + k) == str(tmp_path / "c.pem")
    for k in ("listen_private_key", "connect_private_key"):
        assert _get(cfg, tls + k) == str(tmp_path / "c.key")
    assert _get(cfg, tls + "enable_mtls") is True
    assert _get(cfg, "transport/auth/usrpwd/user") == "twin"
    assert _get(cfg, "transport/auth/usrpwd/password") == "hunter2"
    assert _get(cfg, "transport/auth/usrpwd/dictionary_file") == str(tmp_path / "dict")
    # a certificate and no --zenoh-listen: the default listener is TLS on loopback
    assert _get(cfg, "listen/endpoints") == ["tls/127.0.0.1:0"]


def test_cli_flags_reach_the_options(tmp_path):
    args = build_parser().parse_args([
        "serve", "--from", "zenoh:hydraulics/**", "--zenoh-tls-ca", "ca.pem",
        "--zenoh-tls-cert", "s.pem", "--zenoh-tls-key", "s.key", "--zenoh-tls-mutual",
        "--zenoh-user", "twin", "--zenoh-password-file", "pw", "--zenoh-auth-dictionary", "d"])
    o = options_from_args(args)
    assert (o.tls_root_ca, o.tls_cert, o.tls_key, o.tls_mutual) == ("ca.pem", "s.pem", "s.key", True)
    assert (o.user, o.password_file, o.auth_dictionary) == ("twin", "pw", "d")


@pytest.mark.parametrize("kw, msg", [
    ({"tls_cert": "c.pem"}, "go together"),
    ({"tls_key": "c.key"}, "go together"),
    ({"user": "twin"}, "go together"),
    ({"password_file": "pw"}, "go together"),
    ({"tls_mutual": True}, "needs"),
    ({"tls_root_ca": "missing.pem"}, "not found"),
    ({"tls_root_ca": "notpem.txt"}, "not a PEM"),
    ({"user": "a:b", "password_file": "pw"}, "bad Zenoh user"),
    ({"user": "twin", "password_file": "empty"}, "empty password"),
    ({"auth_dictionary": "baddict"}, ":1: expected 'user:password'"),
])
def test_bad_security_options_are_one_line_errors(tmp_path, monkeypatch, kw, msg):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "notpem.txt").write_text("hello\n")
    (tmp_path / "pw").write_text("x\n")
    (tmp_path / "empty").write_text("\n")
    (tmp_path / "baddict").write_text("no colon here\n")
    with pytest.raises(UserError, match=re.escape(msg)) as ei:
        zenoh_config(SessionOptions(**kw), warn=lambda _l: None)
    assert "\n" not in str(ei.value)


def test_cli_bad_security_option_no_traceback(tmp_path):
    """Through the real CLI: one stderr line, exit 2, before any network use."""
    r = subprocess.run(
        [sys.executable, "-m", "hydrotwin", "serve", "--from", "zenoh:hydraulics/**",
         "--zenoh-tls-cert", str(tmp_path / "nope.pem"), "--zenoh-tls-key", str(tmp_path / "nope.key"),
         "--duration", "0.1", "--quiet"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "nope.pem" in lines[0] and "Traceback" not in r.stderr


# ------------------------------------------------------------------ safe defaults

def test_every_default_listener_is_loopback():
    for mode in ("peer", "router"):
        cfg = zenoh_config(SessionOptions(mode=mode), warn=lambda _l: pytest.fail(_l))
        eps = _get(cfg, "listen/endpoints")
        assert eps and all(is_loopback_endpoint(e) for e in eps)
        assert _get(cfg, "scouting/multicast/enabled") is False
        assert _get(cfg, "scouting/gossip/enabled") is False
    assert _get(zenoh_config(SessionOptions(mode="client")), "listen/endpoints") == []


def test_serve_default_zenoh_session_is_loopback_only():
    """The session ``hydrotwin serve`` opens from its default flags."""
    args = build_parser().parse_args(["serve", "--from", "zenoh:hydraulics/**"])
    warnings: list[str] = []
    cfg = zenoh_config(options_from_args(args), warn=warnings.append)
    assert warnings == []
    assert all(is_loopback_endpoint(e) for e in _get(cfg, "listen/endpoints"))
    assert _get(cfg, "connect/endpoints") == []
    assert unsafe_settings(cfg) == []


def test_wide_plain_listener_warns_not_encrypted():
    cfg = zenoh_config(SessionOptions(listen=("tcp/0.0.0.0:7447",)), warn=lambda _l: None)
    (line,) = unsafe_settings(cfg)
    assert "beyond loopback" in line and "not encrypted" in line
    cfg = zenoh_config(SessionOptions(listen=("tls/0.0.0.0:7447",)), warn=lambda _l: None)
    (line,) = unsafe_settings(cfg)
    assert "not encrypted" not in line


def _sources() -> list[Path]:
    out = []
    for d in ("adapters", "twin", "benchmarks"):
        out += sorted((ROOT / d).rglob("*.py"))
    return out


def test_no_rerun_server_is_started():
    """The Rerun sink connects to a viewer the user names; it never serves gRPC or web."""
    for p in _sources():
        text = p.read_text(encoding="utf-8")
        for call in ("serve_grpc(", "serve_web(", "rr.spawn(", ".spawn("):
            assert call not in text, f"{p.relative_to(ROOT)} calls {call}"


_FORBIDDEN = re.compile(r"\b(?:import\s+pickle|from\s+pickle|pickle\.loads?|cPickle|marshal\.loads?|"
                        r"shelve\.open|yaml\.load\(|yaml\.unsafe_load|(?<![\w.])eval\(|(?<![\w.])exec\(|"
                        r"numpy\.load\(|np\.load\(|allow_pickle\s*=\s*True|__import__\()")


def test_input_is_parsed_never_unpickled_or_evaluated():
    hits = []
    for p in _sources():
        for i, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1):
            code = line.split("#", 1)[0]
            if _FORBIDDEN.search(code):
                hits.append(f"{p.relative_to(ROOT)}:{i}: {line.strip()}")
    assert not hits, "\n".join(hits)


def test_no_config_key_is_a_file_path():
    """No key of the config file names another file (nothing to follow outside where the user
    pointed): any path-like key is an unknown key, one line naming it."""
    from hydrotwin.twin.config import config_from_dict
    from hydrotwin.twin.params import ConfigError

    for section in ("twin", "envelope", "estimator", "blocks", "cylinder", "pump"):
        for key in ("file", "path", "include", "baseline_file", "dbc"):
            with pytest.raises(ConfigError, match=rf"{section}\.{key}: unknown key"):
                config_from_dict({section: {key: "/etc/passwd"}}, "cfg.toml")


def test_zenoh_config_file_is_read_not_executed(tmp_path):
    """A JSON5 file with code in it is a config error, not something run."""
    p = tmp_path / "z.json5"
    p.write_text('__import__("os").system("touch pwned")')
    with pytest.raises(UserError, match="bad Zenoh config"):
        zenoh_config(SessionOptions(config_file=str(p)))
    time.sleep(0.01)
    assert not (tmp_path / "pwned").exists() and not Path("pwned").exists()
