"""Command-line options every twin command shares, and building the twin and sinks from them."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

from hydrotwin.twin import ekf_kernels
from hydrotwin.twin.actuator import Twin

from hydrotwin.adapters.can.layout import NODE_MAX, NODE_MIN
from hydrotwin.adapters.cli.outputs import add_overwrite_argument, check_outputs, rrd_outputs
from hydrotwin.adapters.config_files import load_config, read_text
from hydrotwin.adapters.errors import UserError
from hydrotwin.adapters.runtime.sinks import EventsFileSink, RerunDashboardSink


CONFIG_HELP = "TOML config: circuit parameters and twin settings"


def add_config_argument(p, help: str = CONFIG_HELP) -> None:
    """``--config FILE``: the one config file every command reads (a ``[can]`` section in it
    maps a machine's own CAN layout)."""
    p.add_argument("--config", metavar="FILE", help=help)


def add_machine_arguments(p, verb: str) -> None:
    """``--config`` for the commands that move frames as they are (record, play): the config's
    ``[can]`` section says which frames are the machine's; ``--only-machine`` keeps just those."""
    add_config_argument(p, f"TOML config whose [can] section maps the machine's layout: checked "
                           f"before anything opens; the mapped messages {verb} are reported with "
                           "their rates at the end")
    p.add_argument("--only-machine", action="store_true",
                   help=f"{verb} only the machine's frames (its mapped messages, J1939 transport "
                        "frames of a mapped PGN), not other traffic (needs --config with [can])")


def machine_of(args, kind: str = "can"):
    """The ``MachineMap`` of ``--config`` (None without a config or without ``[can]``: the
    built-in contract), after the whole file is checked; ``kind`` is the traffic the command
    moves (a map is for CAN only)."""
    path = getattr(args, "config", None)
    if path is None:
        machine = None
    else:
        from hydrotwin.adapters.can.machine import load_machine

        load_config(path)  # the whole file, as every command checks it
        machine = load_machine(path)
    if machine is not None and kind != "can":
        raise UserError(f"--config {path}: its [can] section maps CAN frames, this is {kind} traffic")
    if getattr(args, "only_machine", False) and machine is None:
        raise UserError("--only-machine: needs --config with a [can] section")
    return machine


def add_twin_arguments(p) -> None:
    add_config_argument(p)
    p.add_argument("--baseline", metavar="FILE",
                   help="healthy baseline (JSON) from an earlier run's --save-baseline; skips learning")
    p.add_argument("--save-baseline", metavar="FILE", help="write the learned baseline here at the end")
    p.add_argument("--events", metavar="FILE", help="events as JSON lines")
    p.add_argument("--rrd", metavar="FILE", help="Rerun recording of the dashboard (.rrd)")
    p.add_argument("--summary", metavar="FILE", help="summary JSON at the end")
    p.add_argument("--node", type=int, action="append", metavar="N",
                   help=f"CAN node id to estimate, {NODE_MIN}..{NODE_MAX}, repeatable "
                        "(default: every node seen)")
    p.add_argument("--kernels", choices=ekf_kernels.CHOICES,
                   help="the EKF's covariance algebra: numpy (the reference), numba (the same "
                        "compiled: the 'fast' extra), auto (numba where installed; the default, "
                        "or the config's [twin] kernels)")
    add_overwrite_argument(p)


def twin_outputs(args) -> list:
    """Every file a twin command (serve, replay) writes, for the one overwrite policy."""
    return ([getattr(args, k, None) for k in ("events", "summary", "save_baseline", "record")]
            + rrd_outputs(getattr(args, "rrd", None)))


def read_baseline(path: str | None) -> dict[str, float]:
    """{actuator: C_t at 40 C} from a baseline file."""
    if not path:
        return {}
    try:
        doc = json.loads(read_text(path, "baseline file"))
    except json.JSONDecodeError as exc:
        raise UserError(f"{path}: invalid JSON at line {exc.lineno}: {exc.msg}") from None
    acts = doc.get("actuators") if isinstance(doc, dict) else None
    if not isinstance(acts, dict):
        raise UserError(f"{path}: expected {{\"actuators\": {{name: {{...}}}}}}")
    out = {}
    for name, entry in acts.items():
        v = entry.get("leak_coeff_40c_m3_per_s_pa") if isinstance(entry, dict) else None
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v) or v <= 0:
            raise UserError(f"{path}: actuators.{name}.leak_coeff_40c_m3_per_s_pa: expected a positive number")
        out[name] = float(v)
    return out


def write_baseline(path: str, twin: Twin) -> None:
    acts = {name: a.baseline.as_dict() for name, a in sorted(twin.actuators.items())
            if a.baseline.ready}
    Path(path).write_text(json.dumps({"format": "hydrotwin-baseline", "version": 1,
                                      "actuators": acts}, indent=1) + "\n", encoding="utf-8")


def check_twin_args(args) -> None:
    """``--node`` in range (as bench checks it) and the outputs under the one overwrite policy,
    before anything is created: a refused run leaves no file behind."""
    for n in getattr(args, "node", None) or ():
        if not NODE_MIN <= n <= NODE_MAX:
            raise UserError(f"--node: must be in {NODE_MIN}..{NODE_MAX}, got {n}")
    check_outputs(twin_outputs(args), bool(getattr(args, "overwrite", False)))


def twin_config(args):
    """(Params, TwinConfig) of ``--config``, with ``--kernels`` over the config's, checked
    to load (numba asked for and not installed is the user's one-line error)."""
    params, cfg = load_config(getattr(args, "config", None))
    if getattr(args, "kernels", None):
        cfg = replace(cfg, kernels=args.kernels)
    try:
        ekf_kernels.load(cfg.kernels)
    except ekf_kernels.KernelsUnavailable as e:
        raise UserError(f"--kernels (or [twin] kernels): {e}") from None
    return params, cfg


def build_twin(args) -> Twin:
    """The twin from ``--config``, ``--kernels`` and ``--baseline``, after
    :func:`check_twin_args`."""
    check_twin_args(args)
    params, cfg = twin_config(args)
    twin = Twin(params, cfg)
    twin.baselines = read_baseline(getattr(args, "baseline", None))
    return twin


def build_file_sinks(args, twin: Twin, source: str, replay: bool = False) -> list:
    """The sinks of ``--events``, ``--rrd`` and ``--viewer``. ``replay``: the source is a file
    (a replay's ``.rrd`` is flushed by data time alone, in chunks of a minute of each actuator's
    data whatever the number of actuators; a live one also every 5 s of wall time)."""
    sinks: list = []
    if getattr(args, "events", None):
        sinks.append(EventsFileSink(args.events))
    if getattr(args, "rrd", None):
        sinks.append(RerunDashboardSink(path=args.rrd, params=twin.params, source=source,
                                        eff_tol=twin.config.envelope.eff_tol,
                                        flush_wall_s=math.inf if replay else None))
    if getattr(args, "viewer", None):
        sinks.append(RerunDashboardSink(url=args.viewer, params=twin.params, source=source,
                                            eff_tol=twin.config.envelope.eff_tol))
    return sinks
