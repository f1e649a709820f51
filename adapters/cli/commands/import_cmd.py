"""``hydrotwin import uci DIR --out FILE``: a foreign data set as a twin telemetry recording."""

from __future__ import annotations

from hydrotwin.adapters import uci_import as uci
from hydrotwin.adapters.cli.cycle_spec import parse_cycles
from hydrotwin.adapters.cli.outputs import add_overwrite_argument, check_outputs
from hydrotwin.adapters.errors import UserError

HELP = "Convert a foreign data set into a twin recording (uci: the UCI hydraulic test rig)."


def add_arguments(p) -> None:
    sub = p.add_subparsers(dest="kind", metavar="KIND")
    sub.required = True
    u = sub.add_parser("uci", help="UCI 'Condition monitoring of hydraulic systems' (ZeMA rig)",
                       description="Read PS1, FS1, EPS1, TS1 (and cycles.txt, profile.txt) of the "
                                   "UCI hydraulic data set and write a Zenoh telemetry recording, "
                                   "one sample per second. Labels never enter the telemetry.")
    u.add_argument("dir", metavar="DIR", help="data set directory (PS1.txt, FS1.txt, ...)")
    u.add_argument("--out", required=True, metavar="FILE", help="recording to write (.jsonl or .jsonl.gz)")
    u.add_argument("--cycles", metavar="SPEC", help="only these original cycle numbers (0-100,250 or @file)")
    u.add_argument("--rpm", type=float, default=uci.ASSUMED_RPM,
                   help=f"assumed constant motor speed (not measured; default {uci.ASSUMED_RPM:g})")
    u.add_argument("--key", default=uci.DEFAULT_KEY, help=f"Zenoh key (default {uci.DEFAULT_KEY})")
    u.add_argument("--labels-out", metavar="FILE", help="also write the labels as CSV (for grading)")
    u.add_argument("--healthy-out", metavar="FILE",
                   help="also write the cycles labelled leakage 0, one a line (calibrate --cycles @FILE)")
    add_overwrite_argument(u)


def run(args) -> int:
    if args.kind != "uci":
        raise UserError(f"unknown kind {args.kind!r}")
    if not args.rpm > 0:
        raise UserError(f"--rpm must be positive, got {args.rpm}")
    from hydrotwin.adapters.zenoh.telemetry import actuator_from_key

    if actuator_from_key(args.key) is None:
        raise UserError(f"--key {args.key!r}: expected hydraulics/<machine>/<actuator>/telemetry")
    check_outputs([args.out, args.labels_out, args.healthy_out], args.overwrite)
    rig = uci.read_rig(args.dir)
    rows = uci.select_rows(rig, parse_cycles(args.cycles))
    if not len(rows):
        raise UserError(f"--cycles {args.cycles}: none of these cycles is in {args.dir}")
    n = uci.write_recording(rig, args.out, rpm=args.rpm, key=args.key, rows=rows,
                            overwrite=args.overwrite, source=str(args.dir))
    msg = f"{n} cycles, {n * uci.CYCLE_S} samples -> {args.out}"
    if args.labels_out:
        uci.write_labels(rig, args.labels_out, rows)
        msg += f"; labels -> {args.labels_out}"
    if args.healthy_out:
        k = uci.write_healthy(rig, args.healthy_out, rows)
        msg += f"; {k} healthy cycles -> {args.healthy_out}"
    print(msg)
    return 0
