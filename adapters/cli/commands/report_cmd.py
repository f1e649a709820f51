"""``hydrotwin report``: the paper's design point recomputed, row by row."""

from __future__ import annotations

import json
import sys

from hydrotwin.twin.report import format_table, report_rows, rows_as_dicts

from hydrotwin.adapters.config_files import load_params
from hydrotwin.adapters.errors import UserError

HELP = "Recompute Tables II/III and the accumulator example; show where the paper holds."


def add_arguments(p) -> None:
    p.add_argument("--config", metavar="FILE", help="TOML parameter file (keys with units)")
    p.add_argument("--json", action="store_true", help="print one JSON object with 'rows'")
    p.add_argument("--figures", metavar="DIR",
                   help="also draw the paper's Figs. 2-4 as recomputed into DIR (matplotlib, headless)")
    p.add_argument("--format", choices=("png", "svg"), default="png", help="figure format (default png)")


def run(args) -> int:
    params = load_params(args.config)
    rows = report_rows(params)
    if args.json:
        print(json.dumps({"rows": rows_as_dicts(rows)}, indent=1))
    else:
        print(format_table(rows))
        wrong = sum(r.holds is False for r in rows)
        print(f"\n{wrong} of {sum(r.holds is not None for r in rows)} published figures do not hold.")
    if args.figures:
        # matplotlib and the plant load only when figures are asked for (report starts fast)
        from hydrotwin.adapters.figures import write_figures

        try:
            paths = write_figures(args.figures, params, args.format)
        except OSError as exc:
            raise UserError(f"{args.figures}: cannot write figures: {exc.strerror or exc}") from None
        for path in paths:
            print(f"wrote {path}", file=sys.stderr if args.json else sys.stdout)
    return 0
