"""``hydrotwin benchmark``: the speed-and-scale benchmarks of ``benchmarks/``.

Each prints a table (target, measured, reference, ratio, pass) and writes
``benchmarks/results/<name>.json`` (``--quick``: ``<name>.quick.json``, CI-sized runs).
"""

from __future__ import annotations

import sys
from pathlib import Path

from hydrotwin.adapters.errors import UserError

HELP = ("speed and scale benchmarks: replay, live, fleet, memory, growth (or all), and accuracy "
        "(the README's accuracy table); --quick for CI")
NAMES = ("replay", "live", "fleet", "memory", "growth")
ROOT = Path(__file__).resolve().parents[3]


def add_arguments(p) -> None:
    p.add_argument("which", nargs="?", default="all", choices=NAMES + ("all", "accuracy"),
                   help="which benchmark (default all: the five speed and scale ones; accuracy: "
                        "benchmarks/accuracy.py, the README's accuracy table)")
    p.add_argument("--quick", action="store_true", help="CI-sized runs (short, one run each)")


def run(args) -> int:
    if not (ROOT / "benchmarks" / "run_all.py").exists():
        raise UserError("hydrotwin benchmark needs the source tree (benchmarks/ beside adapters/)")
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    if args.which == "accuracy":
        import subprocess

        return subprocess.call([sys.executable, str(ROOT / "benchmarks" / "accuracy.py")])
    from benchmarks import run_all

    names = list(NAMES) if args.which == "all" else [args.which]
    try:
        run_all.run(names, args.quick)
    except RuntimeError as exc:  # a child process failed: one line, not a traceback
        raise UserError(f"benchmark {args.which}: {' '.join(str(exc).split())[:300]}") from None
    return 0
