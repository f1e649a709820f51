"""All speed-and-scale benchmarks (issue #5) in one go: tables printed, benchmarks/results/*.json.

    python -m benchmarks.run_all [--quick] [NAME ...]     # NAME: replay live fleet memory growth
"""

from __future__ import annotations

import importlib
import sys

MODULES = {"replay": "benchmarks.replay_throughput", "live": "benchmarks.live_latency", "fleet": "benchmarks.fleet",
           "memory": "benchmarks.memory", "growth": "benchmarks.cost_growth"}


def run(names: list[str], quick: bool) -> dict:
    out = {}
    for n in names:
        mod = importlib.import_module(MODULES[n])
        out[n] = mod.main(["--quick"] if quick else [])
    return out


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    quick = "--quick" in argv
    names = [a for a in argv if not a.startswith("-")] or list(MODULES)
    bad = [n for n in names if n not in MODULES]
    if bad:
        print(f"unknown benchmark {bad[0]!r}; expected one of {', '.join(MODULES)}", file=sys.stderr)
        return 2
    docs = run(names, quick)
    failed = [f"{n}: {f['name']}" for n, d in docs.items() for f in d["figures"] if f["pass"] is False]
    print("\n" + ("all targets met" if not failed else "targets not met:\n  " + "\n  ".join(failed)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
