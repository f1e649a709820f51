"""Regenerate the shipped bench recordings in ``recordings/`` (byte for byte).

Each run is ``hydrotwin bench --scenario NAME --to NAME.log --fast --start-time 1800000000
--seed 1 --duration S --truth NAME.csv --truth-every 100``, then the plain files are gzipped here
with a fixed header (no name, mtime 0, level 9), because the recorder's own ``.log.gz`` output
is flushed on a wall-clock timer: its decompressed text is the same on every run, its
compressed bytes are not. ``zcat NAME.log.gz`` is exactly what ``--to NAME.log.gz`` would hold.

    python benchmarks/make_recordings.py                 # all, into recordings/
    python benchmarks/make_recordings.py --only nominal --out /tmp/rec
    python benchmarks/make_recordings.py --check         # regenerate into a temp dir and compare
"""

from __future__ import annotations

import argparse
import filecmp
import gzip
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
OUT = REPO / "recordings"
START = 1_800_000_000
SEED = 1
TRUTH_EVERY = 100

# name -> simulated seconds (the scenarios' own durations are 180-900 s; a .log.gz holds
# ~1.1 MB per minute at 1 kHz, so each run is cut to what shows its point; see recordings/README.md)
RUNS: dict[str, float] = {
    "nominal": 45.0,
    "seal-failure": 70.0,
    "sensor-faults": 100.0,
    "cooler-failure": 75.0,
    "pump-wear": 75.0,
}
# faults that take minutes in the built-in scenario run from shortened copies of it here
SCENARIO_FILES = {name: REPO / "recordings" / "scenarios" / f"{name}.toml"
                  for name in ("cooler-failure", "pump-wear")}


def _gzip(src: Path, dst: Path) -> None:
    """Deterministic gzip: no file name, mtime 0, level 9."""
    with src.open("rb") as fin, dst.open("wb") as raw:
        with gzip.GzipFile(filename="", mode="wb", fileobj=raw, compresslevel=9, mtime=0) as gz:
            shutil.copyfileobj(fin, gz, 1 << 20)


def make(name: str, duration_s: float, out: Path, work: Path) -> list[Path]:
    log, truth = work / f"{name}.log", work / f"{name}.csv"
    scenario = str(SCENARIO_FILES.get(name, name))
    cmd = [sys.executable, "-m", "hydrotwin", "bench", "--scenario", scenario, "--to", str(log),
           "--fast", "--start-time", str(START), "--seed", str(SEED), "--duration", f"{duration_s:g}",
           "--truth", str(truth), "--truth-every", str(TRUTH_EVERY), "--overwrite"]
    subprocess.run(cmd, cwd=REPO, check=True)
    made = [out / f"{name}.log.gz", out / f"{name}.truth.csv.gz"]
    _gzip(log, made[0])
    _gzip(truth, made[1])
    log.unlink()
    truth.unlink()
    return made


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--only", action="append", choices=sorted(RUNS))
    ap.add_argument("--check", action="store_true", help="regenerate into a temp dir, compare with --out")
    args = ap.parse_args(argv)
    names = args.only or list(RUNS)
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        target = work / "new" if args.check else args.out
        target.mkdir(parents=True, exist_ok=True)
        bad = 0
        for name in names:
            for p in make(name, RUNS[name], target, work):
                if args.check:
                    same = filecmp.cmp(p, args.out / p.name, shallow=False)
                    bad += not same
                    print(f"{p.name}: {'same' if same else 'DIFFERENT'}")
                else:
                    print(f"{p.name}: {p.stat().st_size / 1e6:.2f} MB")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
