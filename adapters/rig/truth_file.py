"""The plant's truth beside a bench stream: CSV (``.csv`` or ``.csv.gz``), time-aligned by seq.

One header line, then one row every ``every`` samples (those with ``seq % every == 0``; default
10 = 100 Hz). ``seq`` is the sample counter the stream carries, unwrapped (the CAN wire carries
``seq % 256``, Zenoh the full counter); ``t_s`` the sample's time from the start of the run.
Units are in the column names (bar, L/min, rpm at the edge; SI otherwise). The file is flushed
at least every second (gzip with ``Z_SYNC_FLUSH``, so a killed run leaves a readable prefix).
"""

from __future__ import annotations

import gzip
import io
import time
import zlib
from pathlib import Path

import numpy as np

from hydrotwin.twin.plant.scenario import PHASE_KINDS

from hydrotwin.adapters.errors import UserError

# (CSV column, truth key, factor from SI)
COLUMNS: tuple[tuple[str, str, float], ...] = (
    ("t_s", "t_s", 1.0),
    ("x_m", "x_m", 1.0),
    ("v_m_per_s", "v_m_per_s", 1.0),
    ("p_pump_bar", "p_pump_pa", 1e-5),
    ("p_cyl_bar", "p_cyl_pa", 1e-5),
    ("p_tank_bar", "p_tank_pa", 1e-5),
    ("q_pump_lpm", "q_pump_m3_per_s", 6e4),
    ("valve_cmd", "valve_cmd", 1.0),
    ("spool_pos", "spool_pos", 1.0),
    ("t_oil_c", "t_oil_c", 1.0),
    ("n_shaft_rpm", "n_shaft_rad_per_s", 60.0 / (2.0 * np.pi)),
    ("tq_shaft_nm", "tq_shaft_nm", 1.0),
    ("q_relief_lpm", "q_relief_m3_per_s", 6e4),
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
    ("p_heat_w", "p_heat_w", 1.0),
)
HEADER = ",".join(["t_s", "seq"] + [c for c, _, _ in COLUMNS[1:]] + ["phase", "cycle"])
_PHASES = np.array(PHASE_KINDS, dtype=object)


class TruthWriter:
    """Write truth rows of bench chunks to ``path`` (``.csv`` / ``.csv.gz``)."""

    def __init__(self, path: str | Path, every: int = 10, *, overwrite: bool = False,
                 flush_interval_s: float = 0.5) -> None:
        self.path = Path(path)
        name = self.path.name.lower()
        if not (name.endswith(".csv") or name.endswith(".csv.gz")):
            raise UserError(f"{path}: truth file must end in .csv or .csv.gz")
        if every < 1:
            raise UserError(f"--truth-every: must be >= 1, got {every}")
        self.every = int(every)
        self.flush_interval_s = flush_interval_s
        try:
            self._raw = open(self.path, "wb" if overwrite else "xb")
        except FileExistsError:
            raise UserError(f"{path}: exists (choose another name, or pass --overwrite)") from None
        except OSError as exc:
            raise UserError(f"{path}: cannot write: {exc.strerror}") from None
        self._gz = (gzip.GzipFile(filename=self.path.name[:-3], mode="wb", fileobj=self._raw, mtime=0)
                    if name.endswith(".gz") else None)
        self._text = io.TextIOWrapper(self._gz or self._raw, encoding="ascii", newline="\n")
        self._text.write(HEADER + "\n")
        self.rows = 0
        self._last_flush = time.monotonic()
        self.flush()

    def format(self, chunk) -> str:
        """CSV rows of ``chunk`` (a ``hydrotwin.adapters.rig.runner.Chunk``) for the samples kept."""
        sel = np.flatnonzero(chunk.seq % self.every == 0)
        if not len(sel):
            return ""
        tr = chunk.truth
        cols = [chunk.t_s[sel]] + [tr[key][sel] * f for _, key, f in COLUMNS[1:]]
        block = np.column_stack(cols)
        buf = io.StringIO()
        np.savetxt(buf, block, fmt="%.10g", delimiter=",")
        lines = buf.getvalue().splitlines()
        seqs = chunk.seq[sel].tolist()
        phases = _PHASES[tr["phase_code"][sel]].tolist()
        cycles = tr["cycle"][sel].tolist()
        out = []
        for ln, s, ph, cy in zip(lines, seqs, phases, cycles):
            t, _, rest = ln.partition(",")
            out.append(f"{t},{s},{rest},{ph},{cy}\n")
        return "".join(out)

    def write_text(self, text: str) -> None:
        if text:
            self._text.write(text)
            self.rows += text.count("\n")
        if time.monotonic() - self._last_flush >= self.flush_interval_s:
            self.flush()

    def write(self, chunk) -> None:
        self.write_text(self.format(chunk))

    def flush(self) -> None:
        self._text.flush()
        if self._gz is not None:
            self._gz.flush(zlib.Z_SYNC_FLUSH)
        self._raw.flush()
        self._last_flush = time.monotonic()

    def close(self) -> None:
        if self._raw.closed:
            return
        self._text.flush()
        self._text.detach()
        if self._gz is not None:
            self._gz.close()
        self._raw.close()

    def __enter__(self) -> TruthWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def read_truth(path: str | Path) -> dict[str, np.ndarray]:
    """Columns of a truth CSV (numbers as float arrays, ``phase`` as str, ``seq``/``cycle`` int)."""
    p = Path(path)
    opener = gzip.open if p.name.lower().endswith(".gz") else open
    with opener(p, "rt", encoding="ascii") as fh:
        header = fh.readline().strip().split(",")
        rows = [ln.rstrip("\n").split(",") for ln in fh if ln.strip()]
    out: dict[str, np.ndarray] = {}
    for j, name in enumerate(header):
        col = [r[j] for r in rows]
        if name == "phase":
            out[name] = np.array(col, dtype=object)
        elif name in ("seq", "cycle"):
            out[name] = np.array(col, dtype=np.int64)
        else:
            out[name] = np.array(col, dtype=float)
    return out


__all__ = ["TruthWriter", "read_truth", "COLUMNS", "HEADER"]
