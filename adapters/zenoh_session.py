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
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass

from .config_files import read_text
from .errors import UserError

MODES = ("peer", "client", "router")
DEFAULT_LISTEN = ("tcp/127.0.0.1:0",)
# a suggested rendezvous on loopback: the serving side listens here, the others connect here
LOCAL_ENDPOINT = "tcp/127.0.0.1:7447"
LOOPBACK_HOSTS = ("127.", "[::1]", "localhost")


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
    if options.listen:
        put("listen/endpoints", list(options.listen))
    elif not file_sets_listen:
        put("listen/endpoints", [] if mode == "client" else list(DEFAULT_LISTEN))
    if options.connect:
        put("connect/endpoints", list(options.connect))
    # connect failures are retried in the background instead of failing the open, so the
    # twin and the bench may start in either order
    if get("connect/exit_on_failure") is None:
        put("connect/exit_on_failure", {"peer": False, "router": False, "client": True})
    for line in unsafe_settings(cfg):
        (warn or _stderr)(line)
    return cfg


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
        out.append(f"Zenoh listens beyond loopback on {', '.join(wide)}")
    connect = _endpoints_for_mode(json.loads(cfg.get_json("connect/endpoints")), mode)
    far = [ep for ep in connect if not is_loopback_endpoint(ep)]
    if far:
        out.append(f"Zenoh connects beyond loopback to {', '.join(far)}")
    return out


def open_session(options: SessionOptions | None = None, *, warn=None):
    """Open a Zenoh session (use as a context manager); failures become one-line UserErrors."""
    zenoh = _zenoh()
    cfg = zenoh_config(options or SessionOptions(), warn=warn)
    try:
        return zenoh.open(cfg)
    except Exception as exc:
        raise UserError(f"cannot open Zenoh session: {_one_line(exc)}") from None


def add_zenoh_arguments(parser: argparse.ArgumentParser) -> None:
    """The common Zenoh options of every command that talks Zenoh."""
    g = parser.add_argument_group("Zenoh session (default: peer, loopback only, no scouting)")
    g.add_argument("--zenoh-config", metavar="FILE",
                   help="Zenoh JSON5 config file (warns if it scouts or listens beyond loopback)")
    g.add_argument("--zenoh-mode", choices=MODES, default="peer")
    g.add_argument("--zenoh-listen", metavar="ENDPOINT", action="append", default=[],
                   help="listen endpoint, repeatable (default tcp/127.0.0.1:0)")
    g.add_argument("--zenoh-connect", metavar="ENDPOINT", action="append", default=[],
                   help="connect endpoint, repeatable, e.g. tcp/127.0.0.1:7447")


def options_from_args(args: argparse.Namespace) -> SessionOptions:
    return SessionOptions(
        mode=args.zenoh_mode, listen=tuple(args.zenoh_listen), connect=tuple(args.zenoh_connect),
        config_file=args.zenoh_config)
