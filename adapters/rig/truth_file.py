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
from hydrotwin.twin.units import split_unit, to_si

from hydrotwin.adapters.errors import UserError

# Every truth column at the edge, in ``hydrotwin simulate``'s CSV order: CSV column -> truth key.
# The factor from SI comes from the column's unit suffix (``twin.units``: bar, lpm, kw, rpm).
EDGE_KEYS: dict[str, str] = {
    "t_s": "t_s", "x_m": "x_m", "v_m_per_s": "v_m_per_s", "a_m_per_s2": "a_m_per_s2",
    "p_pump_bar": "p_pump_pa", "p_cyl_bar": "p_cyl_pa", "p_tank_bar": "p_tank_pa",
    "q_pump_lpm": "q_pump_m3_per_s", "q_pump_theoretical_lpm": "q_pump_theoretical_m3_per_s",
    "q_pump_leak_lpm": "q_pump_leak_m3_per_s", "q_relief_lpm": "q_relief_m3_per_s",
    "q_unload_lpm": "q_unload_m3_per_s", "q_valve_in_lpm": "q_valve_in_m3_per_s",
    "q_valve_out_lpm": "q_valve_out_m3_per_s", "q_cyl_leak_lpm": "q_cyl_leak_m3_per_s",
    "t_oil_c": "t_oil_c", "valve_cmd": "valve_cmd", "spool_pos": "spool_pos", "unload_cmd": "unload_cmd",
    "n_shaft_rpm": "n_shaft_rad_per_s", "tq_shaft_nm": "tq_shaft_nm", "p_shaft_kw": "p_shaft_w",
    "leak_coeff_m3_per_s_pa": "leak_coeff_m3_per_s_pa", "leak_coeff_40c_m3_per_s_pa": "leak_coeff_40c_m3_per_s_pa",
    "pump_leak_coeff_m3_per_s_pa": "pump_leak_coeff_m3_per_s_pa",
    "pump_leak_coeff_40c_m3_per_s_pa": "pump_leak_coeff_40c_m3_per_s_pa",
    "eta_v": "eta_v", "eta_v_ref": "eta_v_ref", "eta_m": "eta_m", "payload_kg": "payload_kg",
    "cooler_factor": "cooler_factor", "seal_factor": "seal_factor", "pump_wear_factor": "pump_wear_factor",
    "p_heat_kw": "p_heat_w", "p_cooler_kw": "p_cooler_w", "loss_relief_kw": "loss_relief_w",
    "loss_valve_kw": "loss_valve_w", "cycle": "cycle",
}


def edge_columns(names) -> tuple[tuple[str, str, float], ...]:
    """(CSV column, truth key, factor from SI) of each name: an ``EDGE_KEYS`` column, or a truth
    key written as it is (SI, e.g. ``p_heat_w``)."""
    out = []
    for name in names:
        _, unit = split_unit(name)
        out.append((name, EDGE_KEYS.get(name, name), 1.0 if unit is None else 1.0 / to_si(1.0, unit)))
    return tuple(out)


# the bench's truth file: these columns in this order (then seq after t_s, phase and cycle last)
COLUMNS = edge_columns((
    "t_s", "x_m", "v_m_per_s", "p_pump_bar", "p_cyl_bar", "p_tank_bar", "q_pump_lpm", "valve_cmd",
    "spool_pos", "t_oil_c", "n_shaft_rpm", "tq_shaft_nm", "q_relief_lpm", "leak_coeff_m3_per_s_pa",
    "leak_coeff_40c_m3_per_s_pa", "pump_leak_coeff_m3_per_s_pa", "pump_leak_coeff_40c_m3_per_s_pa",
    "eta_v", "eta_v_ref", "eta_m", "payload_kg", "cooler_factor", "seal_factor", "pump_wear_factor",
    "p_heat_w"))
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


__all__ = ["TruthWriter", "read_truth", "COLUMNS", "EDGE_KEYS", "HEADER", "edge_columns"]
