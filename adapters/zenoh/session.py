"""Zenoh sessions: safe, local defaults; options from the command line or a user's JSON5 file.

Default session: mode peer, multicast scouting OFF, gossip scouting OFF, listening only on
``tcp/127.0.0.1:0`` (loopback, any free port), connecting nowhere. Nothing listens on another
interface and nothing is sent beyond loopback unless the user asks for it.

A user file (``--zenoh-config FILE``, Zenoh JSON5) is taken as written; where it leaves scouting
or listen endpoints unset, the safe defaults above fill them in. If the result still enables
multicast scouting or listens beyond loopback (0.0.0.0, [::], another address) one warning line
goes to stderr.

Always close a session (``with open_session(opts) as s:``): an open session with a Python
callback subscriber hangs the interpreter at exit. Receive with channel handlers instead.

Links across hosts: TLS and user/password authentication (Zenoh 1.x config keys)
------------------------------------------------------------------------------
``--zenoh-tls-ca FILE`` (``transport/link/tls/root_ca_certificate``) is the CA that signs the
other side's certificate; ``--zenoh-tls-cert FILE --zenoh-tls-key FILE`` are this side's PEM
certificate and key, set as both ``listen_certificate``/``listen_private_key`` and
``connect_certificate``/``connect_private_key``; ``--zenoh-tls-mutual`` sets ``enable_mtls``
(the listener then refuses clients without a certificate of that CA; a connecting side
presents its own). With a certificate and no ``--zenoh-listen`` the default listener is
``tls/127.0.0.1:0`` instead of plain tcp. Use ``tls/`` locators: ``tls/host:port`` with the
host name or IP address the server certificate names (subjectAltName).

``--zenoh-user U --zenoh-password-file F`` (``transport/auth/usrpwd/user``/``password``; the
password is read from the first line of F so it never shows in ``ps``) authenticate this side;
``--zenoh-auth-dictionary F`` (``transport/auth/usrpwd/dictionary_file``, lines ``user:password``)
makes a listener refuse peers whose credentials are not in F. Passwords travel inside the link:
use them together with TLS across hosts.

Opening a listener beyond loopback is deliberate, never a default: name the address, e.g.
``hydrotwin serve --zenoh-mode router --zenoh-listen tls/0.0.0.0:7447 --zenoh-tls-ca ca.pem
--zenoh-tls-cert server.pem --zenoh-tls-key server.key --zenoh-tls-mutual
--zenoh-auth-dictionary users.txt ...``; a warning line still says that it listens beyond
loopback (and, for a plain ``tcp/`` listener beyond loopback, that the link is not encrypted).
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from dataclasses import dataclass

from hydrotwin.adapters.config_files import read_text
from hydrotwin.adapters.errors import UserError

MODES = ("peer", "client", "router")
DEFAULT_LISTEN = ("tcp/127.0.0.1:0",)
DEFAULT_TLS_LISTEN = ("tls/127.0.0.1:0",)
LOOPBACK_HOSTS = ("127.", "[::1]", "localhost")
# connect/retry default (Zenoh 1.x: period_init_ms 1000, period_max_ms 4000, factor 2)
RECONNECT_RETRY = {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}


@dataclass(frozen=True, slots=True)
class SessionOptions:
    """How to open a Zenoh session. Empty ``listen`` with no config file means DEFAULT_LISTEN
    in peer/router mode and no listener in client mode."""

    mode: str = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    gossip_scouting: bool = False
    config_file: str | None = None  # a Zenoh JSON5 file; the fields above override it if set
    # TLS (PEM files) and user/password authentication: see the module docstring
    tls_root_ca: str | None = None
    tls_cert: str | None = None
    tls_key: str | None = None
    tls_mutual: bool = False
    user: str | None = None
    password_file: str | None = None
    auth_dictionary: str | None = None


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())[:300]


def _zenoh():
    import zenoh  # imported here so address parsing and tests of pure code stay light

    return zenoh


def _check_endpoint(ep: str) -> str:
    if not isinstance(ep, str) or "/" not in ep or ep.startswith("/") or any(c.isspace() for c in ep):
        raise UserError(f"bad Zenoh endpoint {ep!r} (expected e.g. tcp/127.0.0.1:7447)")
    return ep


def is_loopback_endpoint(ep: str) -> bool:
    """True if a locator like ``tcp/127.0.0.1:7447`` or ``tcp/[::1]:0`` names loopback only."""
    _, _, addr = ep.partition("/")
    addr = addr.split("#", 1)[0]
    return addr.startswith(LOOPBACK_HOSTS)


def _endpoints_for_mode(value, mode: str) -> list[str]:
    if isinstance(value, dict):
        value = value.get(mode) or []
    return [str(v) for v in value or []]


def zenoh_config(options: SessionOptions, *, warn=None):
    """Build a ``zenoh.Config`` from ``options`` (and its config file); warns on unsafe results.

    ``warn`` is called with one line per warning (default: print to stderr)."""
    zenoh = _zenoh()
    if options.mode not in MODES:
        raise UserError(f"bad Zenoh mode {options.mode!r} (expected one of {', '.join(MODES)})")
    for ep in options.listen + options.connect:
        _check_endpoint(ep)
    default = zenoh.Config()
    if options.config_file:
        text = read_text(options.config_file, "Zenoh config file")
        try:
            cfg = zenoh.Config.from_json5(text)
        except Exception as exc:  # zenoh.ZError, multi-line
            raise UserError(f"{options.config_file}: bad Zenoh config: {_one_line(exc)}") from None
    else:
        cfg = zenoh.Config()

    def get(key: str):
        return json.loads(cfg.get_json(key))

    def put(key: str, value) -> None:
        try:
            cfg.insert_json5(key, json.dumps(value))
        except Exception as exc:
            raise UserError(f"cannot set Zenoh config {key}={value!r}: {_one_line(exc)}") from None

    from_file = bool(options.config_file)
    # mode: explicit options win; a file's mode stays if options keep the default "peer"
    file_mode = get("mode") if from_file else None
    mode = options.mode if (options.mode != "peer" or not file_mode) else file_mode
    put("mode", mode)
    # scouting: off unless asked for (by options, or explicitly by the file)
    if not from_file or get("scouting/multicast/enabled") is None or options.multicast_scouting:
        put("scouting/multicast/enabled", options.multicast_scouting)
    if not from_file or get("scouting/gossip/enabled") is None or options.gossip_scouting:
        put("scouting/gossip/enabled", options.gossip_scouting)
    if not options.multicast_scouting and get("scouting/multicast/listen") is None:
        put("scouting/multicast/listen", False)
    # listen: options win; else the file's own; else loopback only (not in client mode)
    file_listen = get("listen/endpoints") if from_file else None
    file_sets_listen = from_file and file_listen != json.loads(default.get_json("listen/endpoints"))
    default_listen = DEFAULT_TLS_LISTEN if options.tls_cert else DEFAULT_LISTEN
    if options.listen:
        put("listen/endpoints", list(options.listen))
    elif not file_sets_listen:
        put("listen/endpoints", [] if mode == "client" else list(default_listen))
    if options.connect:
        put("connect/endpoints", list(options.connect))
    # connect failures are retried in the background instead of failing the open, so the
    # twin and the bench may start in either order
    if get("connect/exit_on_failure") is None:
        put("connect/exit_on_failure", {"peer": False, "router": False, "client": True})
    # a lost router or peer is retried every 0.25 s doubling to 1 s (Zenoh's default 1 s doubling
    # to 4 s could leave a client without its restarted router for up to 4 s)
    if get("connect/retry") is None:
        put("connect/retry", dict(RECONNECT_RETRY))
    for key, value in _security_settings(options):
        put(key, value)
    for line in unsafe_settings(cfg):
        (warn or _stderr)(line)
    return cfg


def _pem_file(path: str, what: str) -> str:
    text = read_text(path, what)
    if "-----BEGIN " not in text:
        raise UserError(f"{path}: not a PEM {what} (no '-----BEGIN' line)")
    return str(path)


def _security_settings(options: SessionOptions) -> list[tuple[str, object]]:
    """Config (key, value) pairs for the TLS and user/password options; UserError if incomplete."""
    out: list[tuple[str, object]] = []
    tls = "transport/link/tls/"
    if bool(options.tls_cert) != bool(options.tls_key):
        raise UserError("--zenoh-tls-cert and --zenoh-tls-key go together")
    if options.tls_root_ca:
        out.append((tls + "root_ca_certificate", _pem_file(options.tls_root_ca, "CA certificate")))
    if options.tls_cert:
        cert = _pem_file(options.tls_cert, "certificate")
        key = _pem_file(options.tls_key, "private key")
        out += [(tls + "listen_certificate", cert), (tls + "listen_private_key", key),
                (tls + "connect_certificate", cert), (tls + "connect_private_key", key)]
    if options.tls_mutual:
        if not (options.tls_root_ca and options.tls_cert):
            raise UserError("--zenoh-tls-mutual needs --zenoh-tls-ca, --zenoh-tls-cert and --zenoh-tls-key")
        out.append((tls + "enable_mtls", True))
    if bool(options.user) != bool(options.password_file):
        raise UserError("--zenoh-user and --zenoh-password-file go together")
    auth = "transport/auth/usrpwd/"
    if options.user:
        if ":" in options.user or any(c.isspace() for c in options.user):
            raise UserError(f"bad Zenoh user name {options.user!r} (no ':' or spaces)")
        lines = read_text(options.password_file, "password file").splitlines()
        password = lines[0].strip() if lines else ""
        if not password:
            raise UserError(f"{options.password_file}: empty password file")
        out += [(auth + "user", options.user), (auth + "password", password)]
    if options.auth_dictionary:
        text = read_text(options.auth_dictionary, "auth dictionary")
        for i, line in enumerate(text.splitlines(), 1):
            if line.strip() and (":" not in line or not line.split(":", 1)[0].strip()):
                raise UserError(f"{options.auth_dictionary}:{i}: expected 'user:password'")
        out.append((auth + "dictionary_file", str(options.auth_dictionary)))
    return out


def _stderr(line: str) -> None:
    print(f"hydrotwin: warning: {line}", file=sys.stderr)


def unsafe_settings(cfg) -> list[str]:
    """Warnings for a config that scouts by multicast/gossip or listens beyond loopback."""
    mode = json.loads(cfg.get_json("mode")) or "peer"
    out: list[str] = []
    mc = json.loads(cfg.get_json("scouting/multicast/enabled"))
    if mc is None or mc:
        out.append("Zenoh multicast scouting is enabled: this session announces itself on the LAN")
    gossip = json.loads(cfg.get_json("scouting/gossip/enabled"))
    if gossip is None or gossip:
        out.append("Zenoh gossip scouting is enabled")
    listen = _endpoints_for_mode(json.loads(cfg.get_json("listen/endpoints")), mode)
    wide = [ep for ep in listen if not is_loopback_endpoint(ep)]
    if wide:
        plain = [ep for ep in wide if not ep.startswith(("tls/", "quic/"))]
        out.append(f"Zenoh listens beyond loopback on {', '.join(wide)}"
                   + (" (not encrypted: use tls/ with --zenoh-tls-cert/--zenoh-tls-key)" if plain else ""))
    connect = _endpoints_for_mode(json.loads(cfg.get_json("connect/endpoints")), mode)
    far = [ep for ep in connect if not is_loopback_endpoint(ep)]
    if far:
        out.append(f"Zenoh connects beyond loopback to {', '.join(far)}")
    return out


_RUST_PLACE = re.compile(r"\s+at\s+/\S*?(\.rs:\d+\.?|$)")


def zenoh_message(exc: BaseException) -> str:
    """Zenoh's error text as one line of ours: without the Rust source places (``at
    /root/.cargo/.../tcp.rs:61.``) it appends, which say nothing to a user."""
    text = " ".join(str(exc).split())
    text = _RUST_PLACE.sub("", text)
    text = re.sub(r"\s+at\s+/\S*$", "", text).rstrip(" .")
    return text[:300]


def open_session(options: SessionOptions | None = None, *, warn=None):
    """Open a Zenoh session (use as a context manager); failures become one-line UserErrors.
    The config's warnings (listening beyond loopback...) are given once the session is open, so
    a session that cannot open is one line: the error."""
    zenoh = _zenoh()
    options = options or SessionOptions()
    warnings: list[str] = []
    cfg = zenoh_config(options, warn=warnings.append)
    try:
        session = zenoh.open(cfg)
    except Exception as exc:
        where = "".join(f" (listen {', '.join(options.listen)})" if options.listen else "")
        raise UserError(f"cannot open Zenoh session{where}: {zenoh_message(exc)}") from None
    for line in warnings:
        (warn or _stderr)(line)
    return session


def release(*entities, session=None) -> None:
    """Undeclare Zenoh subscribers, publishers or queryables, then close ``session`` if given,
    ignoring any that are already gone: shutdown (often from a signal handler, or after the
    router died) must neither fail nor hang on them."""
    for e in entities:
        if e is None:
            continue
        try:
            e.undeclare()
        except Exception:  # noqa: BLE001 - a dead session's entities may refuse
            pass
    if session is not None:
        try:
            session.close()
        except Exception:  # noqa: BLE001
            pass


def add_zenoh_arguments(parser: argparse.ArgumentParser) -> None:
    """The common Zenoh options of every command that talks Zenoh."""
    g = parser.add_argument_group("Zenoh session (default: peer, loopback only, no scouting)")
    g.add_argument("--zenoh-config", metavar="FILE",
                   help="Zenoh JSON5 config file (warns if it scouts or listens beyond loopback)")
    g.add_argument("--zenoh-mode", choices=MODES, default="peer",
                   help="peer (default: meets peers it connects to or that connect to it), client "
                        "(through a router it connects to) or router")
    g.add_argument("--zenoh-listen", metavar="ENDPOINT", action="append", default=[],
                   help="listen endpoint, repeatable (default tcp/127.0.0.1:0)")
    g.add_argument("--zenoh-connect", metavar="ENDPOINT", action="append", default=[],
                   help="connect endpoint, repeatable, e.g. tcp/127.0.0.1:7447")
    g.add_argument("--zenoh-tls-ca", metavar="FILE", help="PEM CA certificate that signs the peers' certificates")
    g.add_argument("--zenoh-tls-cert", metavar="FILE",
                   help="PEM certificate of this side (listening, and connecting with --zenoh-tls-mutual)")
    g.add_argument("--zenoh-tls-key", metavar="FILE", help="PEM private key of --zenoh-tls-cert")
    g.add_argument("--zenoh-tls-mutual", action="store_true",
                   help="mutual TLS: both sides present certificates of the CA")
    g.add_argument("--zenoh-user", metavar="USER", help="user name for Zenoh user/password authentication")
    g.add_argument("--zenoh-password-file", metavar="FILE", help="file whose first line is the password")
    g.add_argument("--zenoh-auth-dictionary", metavar="FILE",
                   help="listener: accept only peers whose 'user:password' line is in FILE")


def options_from_args(args: argparse.Namespace) -> SessionOptions:
    return SessionOptions(
        mode=args.zenoh_mode, listen=tuple(args.zenoh_listen), connect=tuple(args.zenoh_connect),
        config_file=args.zenoh_config, tls_root_ca=getattr(args, "zenoh_tls_ca", None),
        tls_cert=getattr(args, "zenoh_tls_cert", None), tls_key=getattr(args, "zenoh_tls_key", None),
        tls_mutual=bool(getattr(args, "zenoh_tls_mutual", False)),
        user=getattr(args, "zenoh_user", None), password_file=getattr(args, "zenoh_password_file", None),
        auth_dictionary=getattr(args, "zenoh_auth_dictionary", None))


def wait_for_subscriber(sink, key: str, args, command: str) -> None:
    """Wait up to ``--wait-subscriber`` s for a subscriber on ``key``: Zenoh keeps no history, so
    what is put before one matches is lost. None: one line and exit 2, unless --publish-anyway."""
    if args.wait_subscriber <= 0 or sink.wait_matching(key=key, timeout_s=args.wait_subscriber):
        return
    if not args.publish_anyway:
        raise UserError(f"no subscriber on {key} within {args.wait_subscriber:g} s (--wait-subscriber); "
                        "nothing published (--publish-anyway publishes into nothing)")
    print(f"hydrotwin {command}: note: no subscriber on {key} within {args.wait_subscriber:g} s; "
          "publishing anyway", file=sys.stderr)


def add_wait_arguments(p) -> None:
    p.add_argument("--wait-subscriber", type=float, default=2.0, metavar="S",
                   help="Zenoh: wait up to S s for a matching subscriber before starting; none "
                        "appearing is an error (default 2; 0 = do not wait)")
    p.add_argument("--publish-anyway", action="store_true",
                   help="Zenoh: publish even if no subscriber appeared within --wait-subscriber")
