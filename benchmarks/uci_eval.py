"""Cross-validated evaluation of the twin's pump-leakage verdicts on the UCI hydraulic test rig.

For each of K folds of the rig's cycles (contiguous blocks by default, which respects drift; or
every K-th cycle), through the command line the user has:

1. ``hydrotwin import uci DIR --cycles @train --out train.jsonl``: the training fold's cycles
   labelled leakage 0 (the labels choose the baseline, nothing else);
2. ``hydrotwin calibrate train.jsonl --config configs/uci-rig.toml --out env.toml``;
3. ``hydrotwin import uci DIR --cycles @test --out test.jsonl`` (all cycles of the test fold);
4. ``hydrotwin replay test.jsonl --config env.toml --fast --summary s.json --events e.jsonl``;

then grades the verdicts of the replay's summary (one per cycle) against the labels:

- severity, 3 classes: leakage none -> ``passed``, weak -> ``warning``, severe -> ``alarm``
  (``undetermined`` counts as wrong): accuracy and the recall of each class;
- detection, binary (``warning`` or ``alarm`` = a leak): recall for weak and for severe leakage,
  false alarms on healthy cycles.

No cycle is graded by a fit that saw it (the map is fitted per fold); the lost-flow bands are
the config's (``configs/uci-rig.toml``), chosen once on the shared half of the data from the
per-class lost flows this script prints. Run:
``python benchmarks/uci_eval.py [--data DIR] [--folds 5] [--split block|interleave]``.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
DEFAULT_DATA = REPO.parent / "shared" / "data" / "uci-hydraulic-1hz"
RIG_CONFIG = REPO / "configs" / "uci-rig.toml"


def _cli(argv: list[str]) -> str:
    """Run a hydrotwin command in-process; its stdout; raise on a non-zero exit."""
    from hydrotwin.adapters.cli.main import main

    buf, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(err):
        rc = main(argv + ["--overwrite"])  # a --work folder is reused from run to run
    if rc != 0:
        raise RuntimeError(f"hydrotwin {' '.join(argv)} -> exit {rc}: {err.getvalue().strip()}")
    return buf.getvalue()


def folds_of(n: int, k: int, split: str) -> np.ndarray:
    if split == "block":
        return (np.arange(n) * k) // n
    if split == "interleave":
        return np.arange(n) % k
    raise ValueError(f"split must be block or interleave, got {split!r}")


def evaluate(data: Path = DEFAULT_DATA, folds: int = 5, split: str = "block",
             work: Path | None = None, config: Path = RIG_CONFIG, log=None) -> dict:
    from hydrotwin.adapters.uci_import import read_rig

    rig = read_rig(data)
    if rig.labels is None:
        raise SystemExit(f"{data}: no profile.txt, nothing to grade against")
    leak = rig.labels[:, 2].astype(int)
    cycles = rig.cycles
    fold = folds_of(len(cycles), folds, split)
    verdict: dict[int, str] = {}
    lost: dict[int, float | None] = {}
    per_fold = []
    tmp = tempfile.TemporaryDirectory() if work is None else None
    wd = Path(tmp.name) if tmp else Path(work)
    wd.mkdir(parents=True, exist_ok=True)
    try:
        for k in range(folds):
            train = cycles[(fold != k) & (leak == 0)]
            test = cycles[fold == k]
            (wd / f"train{k}.txt").write_text("".join(f"{c}\n" for c in train))
            (wd / f"test{k}.txt").write_text("".join(f"{c}\n" for c in test))
            _cli(["import", "uci", str(data), "--cycles", f"@{wd / f'train{k}.txt'}",
                  "--out", str(wd / f"train{k}.jsonl")])
            _cli(["import", "uci", str(data), "--cycles", f"@{wd / f'test{k}.txt'}",
                  "--out", str(wd / f"test{k}.jsonl")])
            cal = _cli(["calibrate", str(wd / f"train{k}.jsonl"), "--config", str(config),
                        "--out", str(wd / f"env{k}.toml")])
            _cli(["replay", str(wd / f"test{k}.jsonl"), "--fast", "--quiet",
                  "--config", str(wd / f"env{k}.toml"), "--summary", str(wd / f"s{k}.json"),
                  "--events", str(wd / f"e{k}.jsonl")])
            summ = json.loads((wd / f"s{k}.json").read_text())
            (act,) = summ["actuators"].values()
            got = {v["cycle"]: v["verdict"] for v in act["cycles"]["verdicts"]}
            lost.update({v["cycle"]: v["lost_flow_lpm"] for v in act["cycles"]["verdicts"]})
            events = [json.loads(line) for line in (wd / f"e{k}.jsonl").read_text().splitlines()]
            ev = {e["cycle"]: e["state"] for e in events if e["kind"] == "cycle_verdict"}
            if ev != got:
                raise RuntimeError(f"fold {k}: events and summary disagree on verdicts")
            missing = set(int(c) for c in test) - set(got)
            if missing:
                raise RuntimeError(f"fold {k}: no verdict for cycles {sorted(missing)[:5]}")
            verdict.update(got)
            per_fold.append({"fold": k, "train_healthy": len(train), "test": len(test),
                             "calibration": cal.strip()})
            if log:
                print(f"fold {k}: {len(train)} healthy training cycles, {len(test)} test; "
                      f"{cal.strip()}", file=log)
    finally:
        if tmp:
            tmp.cleanup()
    got = np.array([verdict[int(c)] for c in cycles])
    flagged = np.isin(got, ("warning", "alarm"))
    undetermined = got == "undetermined"
    want = np.array(CLASS_VERDICT)[np.clip(leak, 0, 2)]
    right = got == want
    lf = np.array([np.nan if lost[int(c)] is None else lost[int(c)] for c in cycles], dtype=float)
    res = {"split": split, "folds": folds, "cycles": int(len(cycles)),
           "healthy": int((leak == 0).sum()), "weak": int((leak == 1).sum()),
           "severe": int((leak == 2).sum()),
           "false_alarm_rate": float(flagged[leak == 0].mean()),
           "weak_recall": float(flagged[leak == 1].mean()),
           "severe_recall": float(flagged[leak == 2].mean()),
           "accuracy_3class": float(right.mean()),
           "recall_3class": {name: float(right[leak == k].mean()) for k, name in enumerate(CLASSES)},
           "confusion": {name: {v: int(((leak == k) & (got == v)).sum()) for v in VERDICT_NAMES}
                         for k, name in enumerate(CLASSES)},
           "lost_flow_lpm_percentiles": {
               name: dict(zip(("min", "p1", "p50", "p99", "max"),
                              (round(float(x), 4) for x in np.nanpercentile(lf[leak == k], [0, 1, 50, 99, 100]))))
               for k, name in enumerate(CLASSES) if np.isfinite(lf[leak == k]).any()},
           "undetermined": int(undetermined.sum()), "per_fold": per_fold}
    return res


CLASSES = ("none", "weak", "severe")  # profile.txt leakage 0, 1, 2
CLASS_VERDICT = ("passed", "warning", "alarm")
VERDICT_NAMES = ("passed", "warning", "alarm", "undetermined")
TARGETS = {"severe_recall": 0.99, "weak_recall": 0.95, "false_alarm_rate": 0.02,
           "accuracy_3class": 0.98, "class_recall": 0.97}


def meets_targets(r: dict) -> bool:
    return (r["severe_recall"] >= TARGETS["severe_recall"] and r["weak_recall"] >= TARGETS["weak_recall"]
            and r["false_alarm_rate"] <= TARGETS["false_alarm_rate"]
            and r["accuracy_3class"] >= TARGETS["accuracy_3class"]
            and min(r["recall_3class"].values()) >= TARGETS["class_recall"])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA)
    ap.add_argument("--folds", type=int, default=5)
    ap.add_argument("--split", choices=("block", "interleave"), default="block")
    ap.add_argument("--work", type=Path, help="keep the fold recordings, configs and summaries here")
    ap.add_argument("--json", action="store_true", help="print the result as JSON")
    a = ap.parse_args(argv)
    if not (a.data / "PS1.txt").exists():
        print(f"{a.data}: UCI hydraulic data set not found (see docs/uci-rig.md)", file=sys.stderr)
        return 2
    r = evaluate(a.data, a.folds, a.split, a.work, log=sys.stderr)
    if a.json:
        print(json.dumps(r, indent=1))
    else:
        print(f"{a.folds}-fold cross-validation ({a.split} split), {r['cycles']} cycles; "
              "no cycle graded by a fit that saw it")
        print(f"  severe-leak recall  {100 * r['severe_recall']:6.2f} %  of {r['severe']}  "
              f"(target >= {100 * TARGETS['severe_recall']:g} %)")
        print(f"  weak-leak recall    {100 * r['weak_recall']:6.2f} %  of {r['weak']}  "
              f"(target >= {100 * TARGETS['weak_recall']:g} %)")
        print(f"  false alarms        {100 * r['false_alarm_rate']:6.2f} %  of {r['healthy']} healthy  "
              f"(target <= {100 * TARGETS['false_alarm_rate']:g} %)")
        print(f"  undetermined cycles {r['undetermined']}")
        print(f"severity (none -> passed, weak -> warning, severe -> alarm):")
        print(f"  3-class accuracy    {100 * r['accuracy_3class']:6.2f} %  of {r['cycles']}  "
              f"(target >= {100 * TARGETS['accuracy_3class']:g} %)")
        for name in CLASSES:
            n = r[name if name != "none" else "healthy"]
            print(f"  recall {name:<7}      {100 * r['recall_3class'][name]:6.2f} %  of {n}  "
                  f"(target >= {100 * TARGETS['class_recall']:g} %)")
        for name, row in r["confusion"].items():
            print(f"  {name:<7} -> " + ", ".join(f"{v} {k}" for k, v in row.items() if v))
        for name, q in r["lost_flow_lpm_percentiles"].items():
            print(f"  lost flow {name:<7} L/min: " + ", ".join(f"{k} {v:.3f}" for k, v in q.items()))
        print("targets met" if meets_targets(r) else "targets NOT met")
    return 0 if meets_targets(r) else 1


if __name__ == "__main__":
    sys.exit(main())
