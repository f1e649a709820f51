"""``hydrotwin simulate``: run the plant under a scenario and write its truth at 1 ms as CSV."""

from __future__ import annotations

import io
import sys
import time

import numpy as np

from hydrotwin.twin.plant.integrate import NewtonFailure
from hydrotwin.twin.plant.simulator import phase_names, simulate

from hydrotwin.adapters.rig.scenario_files import names

from hydrotwin.adapters.cli.outputs import add_overwrite_argument, check_outputs, exists_error
from hydrotwin.adapters.config_files import load_params
from hydrotwin.adapters.errors import UserError
from hydrotwin.adapters.rig.scenario_files import load_scenario
from hydrotwin.adapters.rig.truth_file import EDGE_KEYS, edge_columns

HELP = "simulate the actuator under a scenario and write the true state at 1 ms to CSV (39 columns)"

# every truth column at the edge, in file order (bar, L/min, kW, rpm)
COLUMNS = edge_columns(EDGE_KEYS)


def add_arguments(p) -> None:
    p.add_argument("--scenario", default="nominal",
                   help=f"scenario name ({', '.join(names())}) or path of a scenario TOML file")
    p.add_argument("--duration", type=float, metavar="S",
                   help="simulated seconds (default: the scenario's duration)")
    p.add_argument("--out", required=True, metavar="FILE", help="CSV file to write ('-' = stdout)")
    p.add_argument("--config", metavar="FILE", help="parameter TOML overlaid on the paper's values")
    p.add_argument("--every", type=int, default=1, metavar="N",
                   help="write every N-th 1 ms sample (default 1)")
    add_overwrite_argument(p)


def write_csv(stream, arrays: dict[str, np.ndarray], every: int = 1, chunk: int = 20000) -> int:
    """Write the truth arrays as CSV (header + one row per kept sample); returns rows written."""
    header = ",".join(name for name, _, _ in COLUMNS) + ",phase\n"
    stream.write(header)
    idx = np.arange(0, len(arrays["t_s"]), every)
    phases = phase_names(arrays)
    rows = 0
    for start in range(0, len(idx), chunk):
        sel = idx[start:start + chunk]
        block = np.column_stack([arrays[key][sel] * f for _, key, f in COLUMNS])
        buf = io.StringIO()
        np.savetxt(buf, block, fmt="%.10g", delimiter=",")
        lines = buf.getvalue().splitlines()
        stream.write("".join(f"{ln},{ph}\n" for ln, ph in zip(lines, phases[sel])))
        rows += len(sel)
    return rows


def run(args) -> int:
    scenario = load_scenario(args.scenario)
    params = load_params(args.config)
    duration = scenario.duration_s if args.duration is None else args.duration
    if not duration > 0 or duration > 24 * 3600:
        raise UserError(f"--duration: must be in (0, 86400] s, got {args.duration}")
    if args.every < 1:
        raise UserError(f"--every: must be >= 1, got {args.every}")
    check_outputs([args.out], args.overwrite)
    t0 = time.perf_counter()
    try:
        arrays = simulate(params, scenario, duration)
    except NewtonFailure as exc:  # parameters the solver cannot integrate (e.g. absurd values)
        raise UserError(f"scenario '{scenario.name}': simulation failed: {exc}") from None
    wall = time.perf_counter() - t0
    if args.out == "-":
        rows = write_csv(sys.stdout, arrays, args.every)
    else:
        try:
            with open(args.out, "w" if args.overwrite else "x", encoding="utf-8", newline="") as fh:
                rows = write_csv(fh, arrays, args.every)
        except FileExistsError:  # appeared since the check
            raise exists_error(args.out) from None
        except OSError as exc:
            raise UserError(f"{args.out}: cannot write: {exc.strerror}") from None
    print(f"simulated {duration:g} s of '{scenario.name}' in {wall:.1f} s "
          f"({duration / wall:.0f}x real time); {rows} rows -> {args.out}", file=sys.stderr)
    return 0
