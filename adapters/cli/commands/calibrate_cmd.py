"""``hydrotwin calibrate``: fit the efficiency map to recordings of a healthy machine.

The recordings go through the twin's own decoding and blocks (the config's ``[blocks]``,
``[twin]`` clock); the informative blocks of ``hydrotwin.twin.verdicts.PointSelector`` give measured
eta_o = p q / (tq n) with pressure and oil temperature, and ``hydrotwin.twin.calibration.fit_map`` fits
the map of Eqs. (7)-(9) to them. The output is the base config with ``[efficiency]``,
``[fluid] alpha_per_c`` and ``[envelope] eff_tol`` replaced: ``--config OUT`` then just works.
"""

from __future__ import annotations

import math
import os
import sys
import tomllib
from collections import defaultdict
from dataclasses import replace
from pathlib import Path

import numpy as np
import tomli_w

from hydrotwin.twin.calibration import CalibrationRefused, FitConfig, calibrated_doc, fit_map
from hydrotwin.twin.params import ConfigError
from hydrotwin.twin.actuator import Twin
from hydrotwin.twin.verdicts import PointSelector

from hydrotwin.adapters.config_files import load_config, read_text
from hydrotwin.adapters.cli.cycle_spec import parse_cycles
from hydrotwin.adapters.errors import DamagedInput, UserError
from hydrotwin.adapters.runtime.decode import SampleColumns
from hydrotwin.adapters.runtime.pipeline import Pipeline
from hydrotwin.adapters.recording_base import damage_summary
from hydrotwin.adapters.runtime.replay_source import ReplaySource

HELP = "Fit the efficiency map (and its tolerance band) to recordings of a healthy machine."


def add_arguments(p) -> None:
    p.add_argument("recordings", nargs="+", metavar="RECORDING", help="recordings of a healthy machine")
    p.add_argument("--out", required=True, metavar="FILE", help="calibrated twin config (TOML) to write")
    p.add_argument("--config", metavar="FILE",
                   help="base config (circuit, blocks, verdict settings) copied into the output")
    p.add_argument("--cycles", metavar="SPEC",
                   help="only these cycles (e.g. 0-208,250 or @file, one number a line): "
                        "the healthy ones")
    p.add_argument("--band-k", type=float, default=FitConfig.band_k, metavar="K",
                   help=f"band = K robust sigmas of the per-cycle residual (default {FitConfig.band_k:g})")
    p.add_argument("--fix-alpha", action="store_true",
                   help="keep the config's viscosity-temperature coefficient, do not fit it")
    p.add_argument("--node", type=int, action="append", metavar="N", help="CAN node ids to use")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an existing --out (default: refuse it)")


class PointCollector:
    """A pipeline sink: informative points per actuator (p, T, eta_o, cycle)."""

    def __init__(self, verdict_cfg) -> None:
        self.cfg = verdict_cfg
        self.sel: dict[str, PointSelector] = {}
        self.points: dict[str, list[tuple[float, float, float, int]]] = defaultdict(list)

    def handle(self, outputs) -> None:
        for o in outputs:
            sel = self.sel.get(o.actuator)
            if sel is None:
                sel = self.sel[o.actuator] = PointSelector(self.cfg)
            pt = sel.feed(o.block)
            if pt is not None:
                cyc = (int(math.floor(pt.t_s / self.cfg.cycle_s)) if self.cfg.cycle_s > 0 else -1)
                self.points[o.actuator].append((pt.p_pa, pt.t_c, pt.eta_o, cyc))

    def close(self) -> None:
        pass


def _only_cycles(cols: SampleColumns, keep: set[int], cycle_s: float) -> SampleColumns:
    cyc = np.floor(cols.t_s / cycle_s).astype(np.int64)
    m = np.isin(cyc, list(keep))
    return SampleColumns(cols.actuator, cols.seq[m], cols.t_s[m], cols.values[m], cols.faulty[m],
                         cols.clock)


def _check_finite(v, where: str = "") -> None:
    # TOML could hold nan/inf, but a config that says nan is a fit gone wrong: refuse it
    if isinstance(v, float) and not math.isfinite(v):
        raise UserError(f"cannot write a non-finite value {v} to TOML ({where.lstrip('.')})")
    if isinstance(v, dict):
        for k, x in v.items():
            _check_finite(x, f"{where}.{k}")
    elif isinstance(v, (list, tuple)):
        for x in v:
            _check_finite(x, where)


def toml_text(doc: dict, comments: list[str]) -> str:
    """``doc`` as TOML (tomli-w) under ``comments``."""
    _check_finite(doc)
    try:
        body = tomli_w.dumps(doc)
    except TypeError as exc:
        raise UserError(f"cannot write to TOML: {exc}") from None
    return "".join(f"# {c}\n" for c in comments) + "\n" + body


def _rebase_dbc(doc: dict, config: str | Path, out: str | Path) -> dict:
    """``doc`` with ``[can] dbc`` (relative to the file ``config``) rewritten to resolve from
    the file ``out``: relative to ``out``'s directory where the two share a directory below
    the root (a config moved with its DBC keeps working), else absolute."""
    can = doc.get("can")
    if not isinstance(can, dict) or not isinstance(can.get("dbc"), str) or not can["dbc"]:
        return doc  # no [can] (or a bad one: load_config already said so)
    dbc = Path(can["dbc"])
    target = (dbc if dbc.is_absolute() else Path(config).parent / dbc).resolve()
    out_dir = Path(out).resolve().parent
    try:
        common = Path(os.path.commonpath([target, out_dir]))
    except ValueError:  # another drive (Windows): no relative path exists
        common = None
    if common is None or common == Path(common.anchor):
        new = target.as_posix()
    else:
        new = Path(os.path.relpath(target, out_dir)).as_posix()
    return {**doc, "can": {**can, "dbc": new}}


def run(args) -> int:
    if not args.band_k > 0:
        raise UserError(f"--band-k must be positive, got {args.band_k}")
    if Path(args.out).exists() and not args.overwrite:  # the one overwrite policy, before the fit
        raise UserError(f"{args.out}: exists (choose another name, or pass --overwrite)")
    params, cfg = load_config(args.config)
    base_doc = {}
    if args.config:
        base_doc = tomllib.loads(read_text(args.config, "config file"))  # parsed once already
        base_doc = _rebase_dbc(base_doc, args.config, args.out)  # [can] dbc: from --out's place
    keep = parse_cycles(args.cycles)
    vcfg = cfg.verdicts
    if keep is not None and not vcfg.cycle_s > 0:
        raise UserError("--cycles needs cycles: set [verdicts] cycle_s in the config")
    twin = Twin(params, cfg)
    coll = PointCollector(vcfg)
    pipe = Pipeline(twin, [coll])
    damage = []
    try:
        for path in args.recordings:
            src = ReplaySource(path, args.node, config=args.config, twin=twin)
            for _, cols in src:
                if keep is not None:
                    cols = _only_cycles(cols, keep, vcfg.cycle_s)
                pipe.push(cols)
            damage += src.damage
    finally:
        pipe.finish()
    if not coll.points:
        raise UserError("no informative blocks in the recordings (flow, pressure and oil "
                        "temperature, shaft torque and speed, steady, below the relief)")
    if len(coll.points) > 1:
        raise UserError(f"recordings hold {len(coll.points)} actuators "
                        f"({', '.join(sorted(coll.points))}): calibrate one machine at a time")
    (name, pts), = coll.points.items()
    a = np.array(pts)
    fit_cfg = replace(FitConfig(), band_k=args.band_k, fit_alpha=not args.fix_alpha)
    try:
        cal = fit_map(a[:, 0], a[:, 1], a[:, 2], params.efficiency, params.fluid,
                      groups=a[:, 3] if vcfg.cycle_s > 0 else None, config=fit_cfg)
    except CalibrationRefused as exc:
        raise UserError(f"cannot calibrate {name}: {exc}") from None
    doc = calibrated_doc(base_doc, cal)
    e = cal.emap
    comments = [
        f"hydrotwin calibrate: efficiency map fitted to {cal.n_points} informative blocks of "
        f"{cal.n_groups or 'ungrouped'} cycles of {name}",
        f"recordings: {', '.join(str(p) for p in args.recordings)}"
        + (f"; cycles {args.cycles}" if args.cycles else ""),
        f"pressure {cal.p_range_pa[0] / 1e5:.1f}-{cal.p_range_pa[1] / 1e5:.1f} bar, "
        f"oil {cal.t_range_c[0]:.1f}-{cal.t_range_c[1]:.1f} C",
        f"eta_o at {e.ref_pa / 1e5:g} bar / {e.ref_temp_c:g} C: {e.eta_v0 * e.eta_m0:.4f} "
        "(only the product eta_v0 eta_m0 is identifiable from eta_o; eta_m0 kept from the base map)",
        f"alpha: {cal.alpha_note}",
        "coefficients at a bound (physical sign kept): " + (", ".join(cal.at_bound) or "none"),
        "1-sigma: " + ", ".join(f"{k} {v:.3g}" for k, v in cal.sigmas.items()),
        f"residual: rms {cal.rms:.5f} per block; robust sigma {cal.sigma:.5f} of per-cycle means; "
        f"band eff_tol = {cal.band_k:g} sigma = {cal.eff_tol:.5f}",
    ]
    text = toml_text(doc, comments)
    try:  # the output must load as a config
        from hydrotwin.twin.config import config_from_toml
        config_from_toml(text, str(args.out))
    except ConfigError as exc:
        raise UserError(f"calibrated config does not load: {exc}") from None
    if "can" in doc:  # and its [can] section finds its database from where it is written
        from hydrotwin.adapters.can.machine import machine_from_toml
        machine_from_toml(text, str(args.out), Path(args.out).resolve().parent)
    try:
        Path(args.out).write_text(text, encoding="utf-8")
    except OSError as exc:
        raise UserError(f"{args.out}: cannot write: {exc.strerror}") from None
    print(f"{name}: {cal.n_points} points, {cal.n_groups} cycles; eta_o0 {e.eta_v0 * e.eta_m0:.4f}, "
          f"k_p {e.k_p:.3g}, k_T {e.k_temp:.3g}, k_mu {e.k_mu:.3g}, alpha {cal.alpha_per_c:.3g} "
          f"({'fitted' if cal.alpha_fitted else 'kept'}); band {cal.eff_tol:.4f} -> {args.out}",
          file=sys.stdout)
    if damage:
        raise DamagedInput(f"damaged input: {damage_summary(damage)} (the rest was used)")
    return 0
