"""Fit the efficiency map of Eqs. (7)-(9) to a healthy machine, with its tolerance band.

Every machine differs from the paper's coefficients. Given measured overall efficiencies
eta_o (Eqs. 4-6: p q / P_in) at pump pressures p and oil temperatures T of a healthy machine,
``fit_map`` finds by bounded least squares

    eta_o(p, T) = eta_v0 eta_m0 [1 - k_p (p - p_ref)/P_rated] [1 - k_T (T - T_ref)]
                  [1 - k_mu (exp(-alpha (T - T_ref)) - 1)]

(the offset reading of Eqs. 8-9, NOTES.md; mu/mu_ref from Eq. 7) and the spread of what is
left: the band, saved as the envelope's ``eff_tol`` = ``band_k`` robust standard deviations of
the residual (of per-cycle means when cycles are given, since a verdict judges a cycle's mean).

What eta_o alone can and cannot tell:

- only the product eta_v0 eta_m0 is identifiable: without a shaft-speed measurement (D n) the
  split between volumetric and mechanical efficiency is not in the data. The split keeps the
  base map's eta_m0 (eta_v0 = product / eta_m0, capped at 1);
- k_T (volumetric, falls with T) and k_mu alpha (mechanical, rises with T as the oil thins)
  both act on the slope in T; the curvature in T separates them when alpha is known;
- alpha (Eq. 7) is fitted only "where the data can tell": when its relative standard error is
  below ``alpha_rel_sigma_max`` and it is not pinned on a bound; otherwise it keeps the base
  fluid's value and ``alpha_note`` says why;
- the coefficients are physical signs (k >= 0, as ``hydrotwin.twin.params`` requires): a machine whose
  efficiency rises with pressure (a motor whose efficiency rises with load, when electrical
  power stands in for shaft power) gets k_p = 0 and the rest of the trend goes into the band.

Data that cannot determine the fit is refused (``CalibrationRefused``, one line saying why):
too few points, no pressure spread, no temperature spread, too few cycles for a band.
Pure computation: arrays in, a ``Calibration`` out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.optimize import least_squares

from hydrotwin.twin import physics as ph
from hydrotwin.twin.params import EfficiencyMap, Fluid

NAMES = ("eta_o0", "k_p", "k_temp", "k_mu", "alpha_per_c")
LOWER = np.array([1e-3, 0.0, 0.0, 0.0, 1e-3])
UPPER = np.array([1.0, 10.0, 0.1, 5.0, 0.1])  # alpha: mineral oils 0.02-0.06 1/C


class CalibrationRefused(ValueError):
    """The data cannot determine the fit; the message says why (one line)."""


@dataclass(frozen=True)
class FitConfig:
    band_k: float = 6.0  # eff_tol = band_k robust sigmas of the per-cycle residual (tails are not Gaussian)
    min_points: int = 20
    min_groups: int = 5  # cycles needed for a band of per-cycle means
    p_spread_min_pa: float = 5e5  # 5th-95th percentile range
    t_spread_min_c: float = 5.0
    fit_alpha: bool = True
    alpha_rel_sigma_max: float = 0.25
    # freeing alpha must also explain the data better by this much (chi-square of the drop in
    # the residual sum of squares, in units of its variance): a decision with a margin, so
    # rounding (another BLAS, another CPU) cannot flip it on data near "cannot tell"
    alpha_min_chi2: float = 25.0
    ref_pa: float | None = None  # None: the data's median pressure, rounded to 1 bar


@dataclass(frozen=True)
class Calibration:
    emap: EfficiencyMap
    alpha_per_c: float
    alpha_fitted: bool
    alpha_note: str
    sigma: float  # robust sd of the residual (of per-cycle means if grouped)
    eff_tol: float
    band_k: float
    n_points: int
    n_groups: int
    rms: float  # of the per-point residual
    p_range_pa: tuple[float, float]
    t_range_c: tuple[float, float]
    sigmas: dict[str, float] = field(default_factory=dict)  # 1-sigma of the fitted values
    at_bound: tuple[str, ...] = ()

    def fluid(self, base: Fluid) -> Fluid:
        return replace(base, alpha_per_c=self.alpha_per_c)


def model(theta: np.ndarray, p_pa: np.ndarray, t_c: np.ndarray, ref_pa: float, rated_pa: float,
          ref_temp_c: float) -> np.ndarray:
    """eta_o of the offset map (Eqs. 6-9) without clipping, theta = (eta_o0, k_p, k_T, k_mu, alpha)."""
    e0, kp, kt, kmu, alpha = theta
    dt = t_c - ref_temp_c
    return (e0 * (1.0 - kp * (p_pa - ref_pa) / rated_pa) * (1.0 - kt * dt)
            * (1.0 - kmu * (np.exp(-alpha * dt) - 1.0)))


def _robust_sd(x: np.ndarray) -> float:
    return float(1.4826 * np.median(np.abs(x - np.median(x))))


def _sigmas(jac: np.ndarray, s2: float, rcond: float = 1e-9) -> list[float]:
    """1-sigma of each column's parameter from J'J (via the SVD of J): a direction the data
    does not determine (singular value below ``rcond`` of the largest) gives inf to every
    parameter it involves, instead of a rounding-sized number from inverting a singular matrix."""
    J = np.asarray(jac, dtype=float)
    if J.size == 0:
        return []
    _u, sv, vt = np.linalg.svd(J, full_matrices=False)
    out = []
    weak = sv <= rcond * sv[0] if sv[0] > 0 else np.ones_like(sv, dtype=bool)
    for i in range(J.shape[1]):
        w = vt[:, i] ** 2
        if np.any(weak & (w > 1e-12)):
            out.append(math.inf)
        else:
            out.append(float(math.sqrt(max(s2 * float(np.sum(w[~weak] / sv[~weak] ** 2)), 0.0))))
    return out


def fit_map(p_pa, t_c, eta_o, base_map: EfficiencyMap | None = None, base_fluid: Fluid | None = None,
            groups=None, config: FitConfig | None = None) -> Calibration:
    """Fit the map to healthy-machine points; ``groups`` (e.g. cycle numbers) per point."""
    cfg = config or FitConfig()
    base_map = base_map or EfficiencyMap()
    base_fluid = base_fluid or Fluid()
    p = np.asarray(p_pa, dtype=float).ravel()
    t = np.asarray(t_c, dtype=float).ravel()
    y = np.asarray(eta_o, dtype=float).ravel()
    if not (len(p) == len(t) == len(y)):
        raise CalibrationRefused("pressure, temperature and efficiency arrays differ in length")
    ok = np.isfinite(p) & np.isfinite(t) & np.isfinite(y) & (y > 0) & (y < 1.5)
    g = None if groups is None else np.asarray(groups).ravel()[ok]
    p, t, y = p[ok], t[ok], y[ok]
    n = len(p)
    if n < cfg.min_points:
        raise CalibrationRefused(f"{n} usable points (informative blocks), need at least "
                                 f"{cfg.min_points}")
    p_lo, p_hi = np.percentile(p, [5, 95])
    t_lo, t_hi = np.percentile(t, [5, 95])
    if p_hi - p_lo < cfg.p_spread_min_pa:
        raise CalibrationRefused(
            f"no pressure spread: 90 % of points within {p_lo / 1e5:.1f}-{p_hi / 1e5:.1f} bar "
            f"(need {cfg.p_spread_min_pa / 1e5:g} bar to fit k_p)")
    if t_hi - t_lo < cfg.t_spread_min_c:
        raise CalibrationRefused(
            f"no temperature spread: 90 % of points within {t_lo:.1f}-{t_hi:.1f} C "
            f"(need {cfg.t_spread_min_c:g} C to fit k_T and k_mu)")
    n_groups = 0 if g is None else len(np.unique(g))
    if g is not None and n_groups < cfg.min_groups:
        raise CalibrationRefused(f"{n_groups} cycles with informative data, need at least "
                                 f"{cfg.min_groups} for the tolerance band")
    ref_pa = cfg.ref_pa if cfg.ref_pa is not None else round(float(np.median(p)) / 1e5) * 1e5
    rated, t_ref = base_map.rated_pa, base_map.ref_temp_c
    alpha0 = base_fluid.alpha_per_c

    def solve(free_alpha: bool):
        idx = [0, 1, 2, 3] + ([4] if free_alpha else [])
        x0 = np.array([float(np.median(y)), 0.01, 0.001, 0.05, alpha0])
        x0 = np.clip(x0, LOWER + 1e-9, UPPER - 1e-9)

        def full(xf):
            th = x0.copy()
            th[idx] = xf
            return th

        def resid(xf):
            return model(full(xf), p, t, ref_pa, rated, t_ref) - y

        r = least_squares(resid, x0[idx], bounds=(LOWER[idx], UPPER[idx]), x_scale="jac",
                          xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=2000)
        theta = full(r.x)
        dof = max(n - len(idx), 1)
        ss = float(r.fun @ r.fun)
        # sigmas from the Jacobian of every fitted parameter, those on a bound included: a
        # parameter pinned on its bound still competes for the same signal (alpha acts only
        # through k_mu, so with k_mu pinned at 0 alpha is not in the data at all)
        sig = dict(zip((NAMES[i] for i in idx), _sigmas(r.jac, ss / dof)))
        bound = tuple(NAMES[i] for i, a in zip(idx, r.active_mask) if a != 0)
        return theta, ss, sig, bound

    alpha_fitted, note = False, f"not fitted: kept the base fluid's {alpha0:g} 1/C"
    theta, ss0, sig, bound = solve(False)
    if cfg.fit_alpha:
        th_a, ss_a, sig_a, bound_a = solve(True)
        rel = sig_a.get("alpha_per_c", math.inf) / th_a[4]
        # the drop in the residual sum of squares alpha buys, in units of the residual variance
        chi2 = (ss0 - ss_a) / max(ss_a / max(n - 5, 1), 1e-300)
        if "alpha_per_c" in bound_a:
            note = f"not identifiable (pinned on a bound at {th_a[4]:g}); kept {alpha0:g} 1/C"
        elif "k_mu" in bound_a:
            note = (f"not identifiable (k_mu pinned on its bound: alpha acts only through k_mu); "
                    f"kept {alpha0:g} 1/C")
        elif not rel <= cfg.alpha_rel_sigma_max:
            note = (f"not identifiable (relative sigma {rel:.2f} > {cfg.alpha_rel_sigma_max:g}); "
                    f"kept {alpha0:g} 1/C")
        elif not chi2 >= cfg.alpha_min_chi2:
            note = (f"not identifiable (freeing alpha explains chi2 {chi2:.1f} < "
                    f"{cfg.alpha_min_chi2:g} of the data); kept {alpha0:g} 1/C")
        else:
            theta, sig, bound = th_a, sig_a, bound_a
            alpha_fitted, note = True, f"fitted (relative sigma {rel:.3f}, chi2 {chi2:.0f})"
    e0, kp, kt, kmu, alpha = (float(v) for v in theta)
    eta_m0 = base_map.eta_m0
    eta_v0 = e0 / eta_m0
    if eta_v0 > 1.0:
        eta_v0, eta_m0 = 1.0, e0
    emap = replace(base_map, eta_v0=eta_v0, eta_m0=eta_m0, k_p=kp, k_temp=kt, k_mu=kmu,
                   ref_pa=ref_pa, form="offset")
    # the band, from the map as the twin evaluates it (clipping included)
    fl = replace(base_fluid, alpha_per_c=alpha)
    resid = y - ph.efficiency_map(p, t, emap, fl)[2]
    if g is not None:
        uniq, inv = np.unique(g, return_inverse=True)
        per = np.bincount(inv, weights=resid) / np.bincount(inv)
        sigma = _robust_sd(per)
    else:
        sigma = _robust_sd(resid)
    return Calibration(emap=emap, alpha_per_c=alpha, alpha_fitted=alpha_fitted, alpha_note=note,
                       sigma=sigma, eff_tol=cfg.band_k * sigma, band_k=cfg.band_k, n_points=n,
                       n_groups=n_groups, rms=float(np.sqrt(np.mean(resid**2))),
                       p_range_pa=(float(p.min()), float(p.max())),
                       t_range_c=(float(t.min()), float(t.max())), sigmas=sig, at_bound=bound)


def calibrated_doc(base_doc: dict, cal: Calibration) -> dict:
    """A twin config document: ``base_doc`` with the calibrated map, alpha and band in it."""
    doc = {k: dict(v) if isinstance(v, dict) else v for k, v in base_doc.items()}
    e = cal.emap
    eff = doc.setdefault("efficiency", {})
    for k in list(eff):  # drop keys the calibrated values replace, whatever their unit
        if k.split("_")[0] in ("eta", "k", "ref", "form") or k.startswith("ref_"):
            del eff[k]
    eff.update({"eta_v0": round(e.eta_v0, 6), "eta_m0": round(e.eta_m0, 6),
                "k_p": round(e.k_p, 6), "k_temp": round(e.k_temp, 7), "k_mu": round(e.k_mu, 6),
                "ref_bar": round(e.ref_pa / 1e5, 3), "ref_temp_c": e.ref_temp_c,
                "form": "offset"})
    fluid = doc.setdefault("fluid", {})
    for k in list(fluid):
        if k.startswith("alpha"):
            del fluid[k]
    fluid["alpha_per_c"] = round(cal.alpha_per_c, 6)
    env = doc.setdefault("envelope", {})
    env["eff_tol"] = round(cal.eff_tol, 6)
    if isinstance(doc.get("verdicts"), dict):
        # the map's own 1-sigma per cycle: part of each verdict's lost-flow sigma
        doc["verdicts"]["map_sigma"] = round(cal.sigma, 7)
    return doc
