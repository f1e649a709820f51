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

HELP = "simulate the actuator under a scenario and write the true state at 1 ms to CSV (39 columns)"

# (CSV column, truth key, factor from SI) in file order; bar, L/min, kW, rpm at the edge
COLUMNS: tuple[tuple[str, str, float], ...] = (
    ("t_s", "t_s", 1.0),
    ("x_m", "x_m", 1.0),
    ("v_m_per_s", "v_m_per_s", 1.0),
    ("a_m_per_s2", "a_m_per_s2", 1.0),
    ("p_pump_bar", "p_pump_pa", 1e-5),
    ("p_cyl_bar", "p_cyl_pa", 1e-5),
    ("p_tank_bar", "p_tank_pa", 1e-5),
    ("q_pump_lpm", "q_pump_m3_per_s", 6e4),
    ("q_pump_theoretical_lpm", "q_pump_theoretical_m3_per_s", 6e4),
    ("q_pump_leak_lpm", "q_pump_leak_m3_per_s", 6e4),
    ("q_relief_lpm", "q_relief_m3_per_s", 6e4),
    ("q_unload_lpm", "q_unload_m3_per_s", 6e4),
    ("q_valve_in_lpm", "q_valve_in_m3_per_s", 6e4),
    ("q_valve_out_lpm", "q_valve_out_m3_per_s", 6e4),
    ("q_cyl_leak_lpm", "q_cyl_leak_m3_per_s", 6e4),
    ("t_oil_c", "t_oil_c", 1.0),
    ("valve_cmd", "valve_cmd", 1.0),
    ("spool_pos", "spool_pos", 1.0),
    ("unload_cmd", "unload_cmd", 1.0),
    ("n_shaft_rpm", "n_shaft_rad_per_s", 60.0 / (2.0 * np.pi)),
    ("tq_shaft_nm", "tq_shaft_nm", 1.0),
    ("p_shaft_kw", "p_shaft_w", 1e-3),
    ("leak_coeff_m3_per_s_pa", "leak_coeff_m3_per_s_pa", 1.0),
    ("leak_coeff_40c_m3_per_s_pa", "leak_coeff_40c_m3_per_s_pa", 1.0),
    ("pump_leak_coeff_m3_per_s_pa", "pump_leak_coeff_m3_per_s_pa", 1.0),
    ("pump_leak_coeff_40c_m3_per_s_pa", "pump_leak_coeff_40c_m3_per_s_pa", 1.0),
    ("eta_v", "eta_v", 1.0),
    ("eta_v_ref", "eta_v_ref", 1.0),
    ("eta_m", "eta_m", 1.0),
    ("payload_kg", "payload_kg", 1.0),
    ("cooler_factor", "cooler_factor", 1.0),
    ("seal_factor", "seal_factor", 1.0),
    ("pump_wear_factor", "pump_wear_factor", 1.0),
    ("p_heat_kw", "p_heat_w", 1e-3),
    ("p_cooler_kw", "p_cooler_w", 1e-3),
    ("loss_relief_kw", "loss_relief_w", 1e-3),
    ("loss_valve_kw", "loss_valve_w", 1e-3),
    ("cycle", "cycle", 1.0),
)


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
