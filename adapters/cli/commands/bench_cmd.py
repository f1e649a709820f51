"""``hydrotwin bench``: the virtual test bench — the plant under a scenario, seen through its
sensors, put on a CAN bus, on Zenoh, or straight into a recording file (see ``hydrotwin.adapters.rig.runner``)."""

from __future__ import annotations

import sys
import threading
import time

import can


from hydrotwin.adapters.rig.scenario_files import names
from hydrotwin.twin.plant.sensor_faults import faults_of

from hydrotwin.adapters.address import Address, parse_address
from hydrotwin.adapters.rig.runner import Bench, CanEncoder, ZenohEncoder, run_bench
from hydrotwin.adapters.can.bus import open_bus
from hydrotwin.adapters.can.layout import NODE_MAX, NODE_MIN
from hydrotwin.adapters.cli.outputs import add_overwrite_argument, check_outputs
from hydrotwin.adapters.config_files import load_params
from hydrotwin.adapters.runtime import stop_signals as signals
from hydrotwin.adapters.errors import UserError
from hydrotwin.adapters.rig.scenario_files import load_scenario
from hydrotwin.adapters.recording_files import open_writer
from hydrotwin.adapters.rig.truth_file import TruthWriter
from hydrotwin.adapters.runtime.pipeline import add_speed_arguments, speed_of
from hydrotwin.adapters.zenoh.session import (add_wait_arguments, add_zenoh_arguments, options_from_args,
                                              wait_for_subscriber)
from hydrotwin.adapters.zenoh.telemetry import BATCH_LAYOUTS, actuator_from_key, telemetry_key

HELP = ("virtual test bench: drive the plant through a scenario and publish what its sensors "
        "see (CAN, Zenoh or a recording file)")
DEFAULT_ACTUATOR = "bench/arm"
STOPS_ON_SIGNAL = True  # see hydrotwin.adapters.runtime.stop_signals


def add_arguments(p) -> None:
    p.add_argument("--scenario", default="nominal",
                   help=f"built-in scenario ({', '.join(names())}) or a scenario TOML path")
    p.add_argument("--to", required=True, metavar="ADDRESS",
                   help="can:<iface>:<channel> (virtual, udp_multicast on loopback, socketcan), "
                        "zenoh:<key expr>, or a recording FILE (.log .log.gz .asc .blf .mf4 for "
                        "CAN frames, .jsonl .jsonl.gz for Zenoh records)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--node", type=int, metavar="N", help=f"CAN node id {NODE_MIN}..{NODE_MAX} (default 1)")
    g.add_argument("--actuator", metavar="MACHINE/ACTUATOR",
                   help=f"Zenoh actuator (default {DEFAULT_ACTUATOR} -> "
                        "hydraulics/bench/arm/telemetry); used when the key expression has wildcards")
    p.add_argument("--duration", type=float, metavar="S", help="simulated seconds (default: the scenario's)")
    add_speed_arguments(p, "X times real time (default 1)")
    p.add_argument("--seed", type=int, default=0, help="seed of sensor noise and faults (default 0)")
    p.add_argument("--record", metavar="FILE", help="also write what is put on the wire to FILE "
                   "(CAN: .log .log.gz .asc .blf .mf4; Zenoh: .jsonl .jsonl.gz)")
    p.add_argument("--truth", metavar="FILE", help="write the plant's truth to FILE (.csv or .csv.gz)")
    p.add_argument("--truth-every", type=int, default=10, metavar="N",
                   help="a truth row every N samples (default 10 = 100 Hz)")
    p.add_argument("--config", metavar="FILE", help="parameter TOML overlaid on the paper's values")
    p.add_argument("--batch", type=int, default=1, metavar="N",
                   help="Zenoh: N samples per message (a batch; default 1 = one object)")
    p.add_argument("--batch-layout", choices=BATCH_LAYOUTS, default="rows",
                   help="Zenoh: a batch as an array of objects (rows, default), one object of "
                   "arrays (columns: half the bytes, about half the decode; --batch 1 sends one "
                   "object either way) or packed binary arrays (binary: about a quarter of the columns' "
                   "decode)")
    p.add_argument("--start-time", type=float, metavar="EPOCH",
                   help="timestamp of sample 0 (Unix s; default now): fixed for reproducible files")
    add_overwrite_argument(p)
    add_wait_arguments(p)
    add_zenoh_arguments(p)


def zenoh_key(addr: Address | None, actuator: str | None) -> str:
    """The telemetry key: the address's key expression if it has no wildcard, else the key of
    ``--actuator`` (which must fall inside the expression)."""
    derived = telemetry_key(actuator or DEFAULT_ACTUATOR)
    if actuator_from_key(derived) is None:
        raise UserError(f"--actuator {actuator!r}: expected MACHINE/ACTUATOR without wildcards")
    if addr is None or addr.kind != "zenoh":
        return derived
    expr = addr.key_expr
    if not any(c in expr for c in "*$"):
        if actuator:
            raise UserError(f"--actuator: the key {expr!r} has no wildcard, it is the key itself")
        return expr
    import zenoh

    if not zenoh.KeyExpr(expr).intersects(zenoh.KeyExpr(derived)):
        raise UserError(f"--to zenoh:{expr}: the telemetry key {derived} (from --actuator) "
                        "is not inside this key expression")
    return derived


def _can_sender(bus: can.BusABC, retry_s: float = 1.0):
    def send(msg: can.Message) -> None:
        deadline = None
        while True:
            try:
                bus.send(msg, timeout=0.1)
                return
            except can.CanError as exc:  # a full tx queue: retry a little, then give up
                now = time.monotonic()
                deadline = deadline or now + retry_s
                if now > deadline:
                    raise UserError(f"cannot send frame: {' '.join(str(exc).split())}") from None
                time.sleep(0.001)
    return send


def _check(args) -> None:
    speed_of(args)  # checked before anything opens
    if args.duration is not None and not 0 < args.duration <= 7 * 86400:
        raise UserError(f"--duration: must be in (0, 604800] s, got {args.duration:g}")
    if args.batch < 1:
        raise UserError(f"--batch: must be >= 1, got {args.batch}")
    if args.truth_every < 1:
        raise UserError(f"--truth-every: must be >= 1, got {args.truth_every}")
    if args.wait_subscriber < 0:
        raise UserError("--wait-subscriber must be >= 0")


def run(args) -> int:
    _check(args)
    to = parse_address(args.to)
    carries = to.carries
    if carries == "can" and args.actuator:
        raise UserError("--actuator is for Zenoh outputs; CAN uses --node")
    if carries == "zenoh" and args.node is not None:
        raise UserError("--node is for CAN outputs; Zenoh uses --actuator")
    if carries == "can" and (args.batch != 1 or args.batch_layout != "rows"):
        raise UserError("--batch and --batch-layout are for Zenoh outputs (a CAN frame carries "
                        "its own sample)")
    node = 1 if args.node is None else args.node
    if not NODE_MIN <= node <= NODE_MAX:
        raise UserError(f"--node: must be in {NODE_MIN}..{NODE_MAX}, got {node}")
    rec = parse_address(args.record) if args.record else None
    if rec is not None and (rec.kind != "file" or rec.carries != carries):
        raise UserError(f"--record {args.record}: expected a {carries} recording file "
                        + ("(.log .log.gz .asc .blf .mf4)" if carries == "can" else "(.jsonl .jsonl.gz)"))
    key = zenoh_key(to, args.actuator) if carries == "zenoh" else None
    # one overwrite policy; .mf4 writable; all before any file is created
    check_outputs([to.path if to.kind == "file" else None, args.record, args.truth], args.overwrite)

    scenario = load_scenario(args.scenario)
    faults_of(scenario)  # validate [[sensor_fault]] before opening anything
    params = load_params(args.config)
    from hydrotwin.adapters.can.machine import load_machine
    machine = load_machine(args.config) if carries == "can" else None  # [can]: the machine's layout
    if machine is not None:
        from hydrotwin.adapters.can.machine_encoder import machine_resolutions
        from hydrotwin.adapters.rig.runner import dbc_resolutions
        bench = Bench(params, scenario, seed=args.seed,
                      resolution={**dbc_resolutions(), **machine_resolutions(machine)})
    else:
        bench = Bench(params, scenario, seed=args.seed)
    duration = scenario.duration_s if args.duration is None else args.duration
    start = time.time() if args.start_time is None else float(args.start_time)
    encoder = CanEncoder(node, start) if carries == "can" else ZenohEncoder(key, args.batch, start, args.batch_layout)
    if machine is not None:
        from hydrotwin.adapters.can.machine_encoder import MachineEncoder
        encoder = MachineEncoder(machine, start, sa=args.node, seed=args.seed)

    stop = threading.Event()
    put_back = signals.install_stop(stop)
    closers: list = []
    sinks: list = []
    truth = None
    zs = None
    try:
        def file_writer(path: str):
            w = open_writer(path, overwrite=args.overwrite,
                            header={"source": "hydrotwin bench", "scenario": scenario.name,
                                    "seed": args.seed, "start_time": start})
            closers.append(w.close)
            return w.write if carries == "can" else lambda item: w.write_raw(*item)

        if to.kind == "file":
            sinks.append(file_writer(to.path))
        elif to.kind == "can":
            kw = {"preserve_timestamps": True} if to.interface == "virtual" else {}
            bus = open_bus(to, **kw)
            closers.append(bus.shutdown)
            sinks.append(_can_sender(bus))
        else:
            from hydrotwin.adapters.zenoh.telemetry import ZenohTelemetryPublisher
            zs = ZenohTelemetryPublisher(options_from_args(args), layout=args.batch_layout)
            closers.append(zs.close)
            wait_for_subscriber(zs, key, args, "bench")
            sinks.append(lambda item: zs.put_raw(item[1], item[2]))
        if rec is not None:
            sinks.append(file_writer(rec.path))
        if args.truth:
            truth = TruthWriter(args.truth, args.truth_every, overwrite=args.overwrite)
            closers.append(truth.close)
        stats = run_bench(bench, encoder, sinks, duration_s=duration,
                          speed=speed_of(args), stop=stop, truth=truth)
    finally:
        for close in reversed(closers):
            try:
                close()
            except Exception as exc:  # keep closing the others; report one line
                print(f"hydrotwin bench: warning: close failed: {' '.join(str(exc).split())}",
                      file=sys.stderr)
        put_back()
    unit = "frames" if carries == "can" else "messages"
    print(f"bench {scenario.name} -> {args.to}: {stats.line(unit)}"
          + (" (stopped)" if stop.is_set() else ""), file=sys.stderr)
    if zs is not None:
        print(f"bench: {zs.delivery_line()}", file=sys.stderr)
    return 0

