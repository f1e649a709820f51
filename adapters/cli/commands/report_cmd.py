"""``hydrotwin report``: the paper's design point recomputed, row by row."""

from __future__ import annotations

import json

from hydrotwin.twin.report import format_table, report_rows, rows_as_dicts

from hydrotwin.adapters.config_files import load_params

HELP = "Recompute Tables II/III and the accumulator example; show where the paper holds."


def add_arguments(p) -> None:
    p.add_argument("--config", metavar="FILE", help="TOML parameter file (keys with units)")
    p.add_argument("--json", action="store_true", help="print one JSON object with 'rows'")


def run(args) -> int:
    rows = report_rows(load_params(args.config))
    if args.json:
        print(json.dumps({"rows": rows_as_dicts(rows)}, indent=1))
    else:
        print(format_table(rows))
        wrong = sum(r.holds is False for r in rows)
        print(f"\n{wrong} of {sum(r.holds is not None for r in rows)} published figures do not hold.")
    return 0
