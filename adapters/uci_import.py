"""The UCI "Condition monitoring of hydraulic systems" rig as a Zenoh telemetry recording.

The data set (ZeMA gGmbH, Helwig, Pignanelli, Schuetze, I2MTC 2015, CC BY 4.0) is a set of
tab-separated matrices, one row per 60 s load cycle, one column per second. This module reads
the four channels a pump-circuit twin needs and writes a ``hydrotwin-zenoh-jsonl`` recording,
one sample per second, one Zenoh message (a JSON array of 60 samples) per cycle:

=============  ===========  =====================================================================
rig matrix     telemetry    meaning
=============  ===========  =====================================================================
PS1 (bar)      p_pump_bar   pump outlet pressure
FS1 (L/min)    q_pump_lpm   main flow (downstream of the pressure relief valve)
TS1 (C)        t_oil_c      oil temperature
EPS1 (W)       tq_nm        motor ELECTRICAL power / the assumed speed (there is no torque sensor)
(none)         n_rpm        the assumed constant motor speed (there is no speed sensor)
=============  ===========  =====================================================================

Shaft power as the twin computes it, ``tq * n``, is therefore the motor's electrical power: the
motor's losses become part of what the twin calls pump efficiency. The speed is an assumption
(``ASSUMED_RPM``, a 4-pole induction motor on 50 Hz); eta_o = p q / (tq n) does not depend on it.

Time and cycles: sample ``s`` of original cycle ``c`` has ``t = 60 c + s + 0.5`` (the per-second
means belong to the middle of their second) and an extra ``cycle`` key (the decoder ignores
unknown keys and keeps the sample); ``seq`` counts the samples written (the sender's counter:
no sample is lost between them). The shared half of the data holds every other cycle, so the
recording has a 60 s silence between cycles. The labels (``profile.txt``)
are never written into the telemetry: ``write_labels`` puts them in a separate CSV.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hydrotwin.adapters.errors import UserError
from hydrotwin.adapters.zenoh.jsonl_recording import JsonlRecordingWriter

CYCLE_S = 60
ASSUMED_RPM = 1440.0
CHANNELS = ("PS1", "FS1", "EPS1", "TS1")
LABEL_COLUMNS = ("cooler_pct", "valve_pct", "leakage", "accumulator_bar", "stable")
DEFAULT_KEY = "hydraulics/uci-rig/pump/telemetry"


@dataclass
class RigData:
    """The rig's matrices (rows = cycles in file order) and the original cycle numbers."""

    cycles: np.ndarray  # (n,) int, original cycle number of each row
    ps1_bar: np.ndarray  # (n, 60)
    fs1_lpm: np.ndarray
    eps1_w: np.ndarray
    ts1_c: np.ndarray
    labels: np.ndarray | None  # (n, 5) from profile.txt, or None if absent


def _read_matrix(path: Path, cols: int | None) -> np.ndarray:
    """A tab-separated numeric matrix; one-line errors naming file and line."""
    try:
        text = path.read_text(encoding="latin-1")
    except FileNotFoundError:
        raise UserError(f"{path}: not found (is this the UCI hydraulic data set directory?)") from None
    except OSError as exc:
        raise UserError(f"{path}: cannot read: {exc.strerror}") from None
    rows = []
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        parts = line.split()
        if cols is not None and len(parts) != cols:
            raise UserError(f"{path}:{n}: expected {cols} columns, found {len(parts)}")
        try:
            row = [float(x) for x in parts]
        except ValueError:
            bad = next(x for x in parts if not _is_float(x))
            raise UserError(f"{path}:{n}: not a number: {bad[:30]!r}") from None
        if not all(math.isfinite(v) for v in row):
            raise UserError(f"{path}:{n}: NaN or infinite value")
        rows.append(row)
    if not rows:
        raise UserError(f"{path}: empty")
    width = len(rows[0])
    for n, r in enumerate(rows, 1):
        if len(r) != width:
            raise UserError(f"{path}: row {n} has {len(r)} columns, row 1 has {width}")
    return np.array(rows, dtype=float)


def _is_float(x: str) -> bool:
    try:
        float(x)
        return True
    except ValueError:
        return False


def read_rig(directory: str | Path) -> RigData:
    """Read PS1, FS1, EPS1, TS1, cycles.txt (optional) and profile.txt (optional) from ``directory``."""
    d = Path(directory)
    if not d.is_dir():
        raise UserError(f"{d}: not a directory")
    mats = {name: _read_matrix(d / f"{name}.txt", CYCLE_S) for name in CHANNELS}
    n = len(mats["PS1"])
    for name, m in mats.items():
        if len(m) != n:
            raise UserError(f"{d / (name + '.txt')}: {len(m)} cycles, PS1.txt has {n}")
    cyc_path = d / "cycles.txt"
    if cyc_path.exists():
        c = _read_matrix(cyc_path, 1)[:, 0]
        if len(c) != n:
            raise UserError(f"{cyc_path}: {len(c)} rows, PS1.txt has {n}")
        if np.any(c != np.round(c)) or np.any(c < 0):
            raise UserError(f"{cyc_path}: cycle numbers must be non-negative whole numbers")
        cycles = c.astype(np.int64)
        if np.any(np.diff(cycles) <= 0):
            i = int(np.flatnonzero(np.diff(cycles) <= 0)[0]) + 2
            raise UserError(f"{cyc_path}:{i}: cycle numbers must increase")
    else:
        cycles = np.arange(n, dtype=np.int64)
    prof_path = d / "profile.txt"
    labels = None
    if prof_path.exists():
        labels = _read_matrix(prof_path, len(LABEL_COLUMNS))
        if len(labels) != n:
            raise UserError(f"{prof_path}: {len(labels)} rows, PS1.txt has {n}")
    return RigData(cycles, mats["PS1"], mats["FS1"], mats["EPS1"], mats["TS1"], labels)


def cycle_samples(rig: RigData, row: int, rpm: float = ASSUMED_RPM, seq0: int = 0) -> list[dict]:
    """The 60 telemetry objects of one cycle (edge units, as the Zenoh contract has them);
    ``seq0`` is the sequence number of its first sample."""
    c = int(rig.cycles[row])
    omega = rpm * 2.0 * math.pi / 60.0
    out = []
    for s in range(CYCLE_S):
        out.append({
            "seq": seq0 + s,
            "t": round(c * CYCLE_S + s + 0.5, 6),
            "p_pump_bar": round(float(rig.ps1_bar[row, s]), 5),
            "q_pump_lpm": round(float(rig.fs1_lpm[row, s]), 6),
            "t_oil_c": round(float(rig.ts1_c[row, s]), 4),
            "n_rpm": rpm,
            "tq_nm": round(float(rig.eps1_w[row, s]) / omega, 6),
            "cycle": c,
        })
    return out


def select_rows(rig: RigData, cycles: set[int] | None) -> np.ndarray:
    if cycles is None:
        return np.arange(len(rig.cycles))
    return np.flatnonzero(np.isin(rig.cycles, sorted(cycles)))


def write_recording(rig: RigData, out: str | Path, *, rpm: float = ASSUMED_RPM,
                    key: str = DEFAULT_KEY, rows: np.ndarray | None = None,
                    overwrite: bool = True, source: str = "") -> int:
    """Write the rig (or ``rows`` of it) as a telemetry recording; returns the cycles written.

    The receive time ``rt`` of each message is the sender time of its last sample (the data
    carries no wall clock; it starts at 0).
    """
    rows = np.arange(len(rig.cycles)) if rows is None else rows
    header = {"source": "UCI condition monitoring of hydraulic systems (ZeMA gGmbH, CC BY 4.0)",
              # the directory's name only: a recording that ships must not carry a machine's path
              "source_dir": Path(source).name if source else "", "cycle_s": CYCLE_S, "samples_per_s": 1,
              "assumed": {"n_rpm": rpm, "tq_nm": "EPS1 motor electrical power / assumed speed"},
              "channels": {"p_pump_bar": "PS1", "q_pump_lpm": "FS1", "t_oil_c": "TS1",
                           "tq_nm": "EPS1"}}
    with JsonlRecordingWriter(out, header=header, overwrite=overwrite) as w:
        for i, r in enumerate(rows):
            objs = cycle_samples(rig, int(r), rpm, seq0=i * CYCLE_S)
            payload = json.dumps(objs, separators=(",", ":"), allow_nan=False).encode()
            w.write_raw(objs[-1]["t"], key, payload)
    return len(rows)


def write_labels(rig: RigData, path: str | Path, rows: np.ndarray | None = None) -> None:
    """The labels as CSV (``cycle`` plus ``LABEL_COLUMNS``): for grading, never telemetry."""
    if rig.labels is None:
        raise UserError("no profile.txt in the data set directory: no labels to write")
    rows = np.arange(len(rig.cycles)) if rows is None else rows
    lines = ["cycle," + ",".join(LABEL_COLUMNS)]
    for r in rows:
        lines.append(",".join([str(int(rig.cycles[r]))] + [f"{v:g}" for v in rig.labels[r]]))
    _write_text(path, "\n".join(lines) + "\n")


def write_healthy(rig: RigData, path: str | Path, rows: np.ndarray | None = None) -> int:
    """Cycle numbers labelled internal pump leakage 0, one a line (for ``calibrate --cycles @``)."""
    if rig.labels is None:
        raise UserError("no profile.txt in the data set directory: cannot tell healthy cycles")
    rows = np.arange(len(rig.cycles)) if rows is None else rows
    ok = [int(rig.cycles[r]) for r in rows if rig.labels[r, 2] == 0]
    _write_text(path, "# cycles labelled internal pump leakage 0 (profile.txt column 3)\n"
                + "".join(f"{c}\n" for c in ok))
    return len(ok)


def _write_text(path: str | Path, text: str) -> None:
    try:
        Path(path).write_text(text, encoding="utf-8")
    except OSError as exc:
        raise UserError(f"{path}: cannot write: {exc.strerror}") from None
