"""One efficiency verdict per load cycle: measured eta_o against the (calibrated) map.

A machine that repeats a load cycle (the UCI test rig: 60 s) is judged cycle by cycle. In each
block the twin measures the overall efficiency directly, Eqs. (4)-(6):

    eta_o = P_h / P_in = p q / (tq n)

and compares it with what the map of Eqs. (7)-(9) expects at that pressure and oil temperature.
Only informative blocks count (``PointSelector``): flow delivered (``q >= q_min``), pressure in
``[p_min, p_max]`` (below the relief valve's cracking pressure: while the relief is open its flow
is not measured, so p q is not the pump's hydraulic power), steady (pressure and flow changed
little since the previous block: accumulator charge and discharge transients are not the pump's
steady efficiency). At the end of a cycle the mean departure eta_o - eta_map over its informative
blocks is the cycle's statistic. Fewer than ``min_informative`` informative blocks: the cycle is
``undetermined``.

Severity: the pump flow lost against the healthy map. At the same pressure p, temperature and
input power P_in, the healthy machine would deliver q_map = eta_map P_in / p (Eq. 6 solved for
q), so each informative block says

    lost_flow = q_map - q = (eta_map - eta_o) P_in / p        (m3/s)

(a worn pump's internal leakage, Eq. 8's volumetric loss, is exactly such a flow). The cycle's
``lost_flow`` is the mean over its informative blocks; its sigma combines the within-cycle scatter
(standard error of that mean) with the map's own uncertainty (``map_sigma``, the healthy cycles'
per-cycle residual spread that calibration measures, in eta_o, times P_in / p). Verdicts:

- ``alarm`` when lost_flow > ``lost_flow_alarm``, ``warning`` when > ``lost_flow_warning``,
  ``passed`` otherwise (bands set: ``lost_flow_warning_lpm``, ``lost_flow_alarm_lpm``);
- without lost-flow bands (both 0), ``alarm`` when the departure is below ``-eff_tol`` (the
  envelope's efficiency band), ``passed`` otherwise;
- ``undetermined``: too few informative blocks (lost_flow and its sigma are then null).

The cycle of a block is ``floor(t / cycle_s)`` of its sender time (the recording keeps the
rig's cycle numbers in its time base). Pure computation: no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hydrotwin.twin import physics as ph
from hydrotwin.twin.blocks import CH, Block
from hydrotwin.twin.envelope import Event
from hydrotwin.twin.params import EfficiencyMap, Fluid


@dataclass(frozen=True)
class VerdictConfig:
    cycle_s: float = 0.0  # 0: no per-cycle verdicts
    q_min_m3_per_s: float = 5e-3 / 60.0  # 5 L/min
    p_min_pa: float = 100e5
    p_max_pa: float = 180e5  # below the relief valve
    dp_max_pa: float = 2e5  # change since the previous block
    dq_max_m3_per_s: float = 0.3e-3 / 60.0
    min_informative: int = 5
    # severity bands on the pump flow lost against the healthy map (0: judge on eff_tol instead)
    lost_flow_warning_m3_per_s: float = 0.0
    lost_flow_alarm_m3_per_s: float = 0.0
    # the healthy map's own 1-sigma in eta_o (per cycle; calibration writes it); 0: unknown
    map_sigma: float = 0.0
    keep_list: int = 100000  # verdicts listed in the summary (the counts are always complete)


@dataclass(frozen=True)
class Point:
    """One informative block: sender time, pressure, oil temperature, measured eta_o, and the
    input (shaft) power and delivered flow it was measured from."""

    t_s: float
    p_pa: float
    t_c: float
    eta_o: float
    p_in_w: float = math.nan
    q_m3_per_s: float = math.nan


class PointSelector:
    """Decides which blocks are informative and measures eta_o in them (Eqs. 4-6)."""

    def __init__(self, config: VerdictConfig) -> None:
        self.cfg = config
        self._prev: tuple[float, float] | None = None

    def feed(self, b: Block) -> Point | None:
        c = self.cfg
        m = b.mean
        p, q = m[CH["p_pump_pa"]], m[CH["q_pump_m3_per_s"]]
        t_c, tq, n = m[CH["t_oil_c"]], m[CH["tq_shaft_nm"]], m[CH["n_shaft_rad_per_s"]]
        prev, self._prev = self._prev, (p, q)
        if not all(math.isfinite(v) for v in (p, q, t_c, tq, n)) or prev is None:
            return None
        if not (q >= c.q_min_m3_per_s and c.p_min_pa <= p <= c.p_max_pa and tq * n > 0):
            return None
        if not (abs(p - prev[0]) <= c.dp_max_pa and abs(q - prev[1]) <= c.dq_max_m3_per_s):
            return None
        p_in = float(tq * n)
        return Point(b.t_mid_s, float(p), float(t_c), float(ph.hydraulic_power(q, p) / p_in),
                     p_in, float(q))


@dataclass(frozen=True)
class VerdictEvent(Event):
    """An ``Event`` of kind ``cycle_verdict`` (``state`` = the verdict) with the cycle, its
    departure, the lost flow with its sigma (L/min at the edge) and the point count."""

    cycle: int = -1
    departure: float = math.nan
    informative: int = 0
    lost_flow_m3_per_s: float = math.nan
    lost_flow_sigma_m3_per_s: float = math.nan

    def as_dict(self) -> dict:
        d = super().as_dict()
        d["cycle"] = self.cycle
        d["verdict"] = self.state
        d["departure"] = _r(self.departure, 1.0)
        d["lost_flow_lpm"] = _r(self.lost_flow_m3_per_s, LPM)
        d["lost_flow_sigma_lpm"] = _r(self.lost_flow_sigma_m3_per_s, LPM)
        d["informative"] = self.informative
        return d


LPM = 60000.0  # L/min per m3/s (edge unit of the lost flow)
VERDICTS = ("passed", "warning", "alarm", "undetermined")


def _r(x: float, k: float) -> float | None:
    return None if not math.isfinite(x) else round(float(x) * k, 6)


@dataclass
class CycleVerdicts:
    """One actuator's per-cycle verdicts: ``update(block)`` each block, ``finish()`` at the end."""

    actuator: str
    emap: EfficiencyMap
    fluid: Fluid
    eff_tol: float
    config: VerdictConfig = field(default_factory=VerdictConfig)

    def __post_init__(self) -> None:
        self.selector = PointSelector(self.config)
        self._cycle: int | None = None
        self._dep: list[float] = []
        self._eta: list[float] = []
        self._exp: list[float] = []
        self._lost: list[float] = []
        self._scale: list[float] = []  # P_in / p: eta_o to flow
        self._t_last = math.nan
        self.verdicts: list[dict] = []
        self.counts = dict.fromkeys(VERDICTS, 0)

    def expected(self, p_pa: float, t_c: float) -> float:
        return ph.overall_efficiency_at(p_pa, t_c, self.emap, self.fluid)

    def update(self, b: Block) -> list[Event]:
        cyc = int(math.floor(b.t_mid_s / self.config.cycle_s))
        out = []
        if self._cycle is not None and cyc != self._cycle:
            out += self.finish()
        self._cycle = cyc
        self._t_last = b.t_s
        pt = self.selector.feed(b)
        if pt is not None:
            e = self.expected(pt.p_pa, pt.t_c)
            self._eta.append(pt.eta_o)
            self._exp.append(e)
            self._dep.append(pt.eta_o - e)
            scale = pt.p_in_w / pt.p_pa if math.isfinite(pt.p_in_w) else math.nan
            self._scale.append(scale)
            self._lost.append((e - pt.eta_o) * scale)
        return out

    def grade(self, dep: float, lost: float) -> str:
        """The verdict of a determined cycle (see the module's docstring)."""
        c = self.config
        if c.lost_flow_alarm_m3_per_s > 0 or c.lost_flow_warning_m3_per_s > 0:
            if c.lost_flow_alarm_m3_per_s > 0 and lost > c.lost_flow_alarm_m3_per_s:
                return "alarm"
            if c.lost_flow_warning_m3_per_s > 0 and lost > c.lost_flow_warning_m3_per_s:
                return "warning"
            return "passed"
        return "alarm" if dep < -self.eff_tol else "passed"

    def finish(self) -> list[Event]:
        """Close the current cycle (end of a cycle or of the stream): its verdict event."""
        if self._cycle is None:
            return []
        n = len(self._dep)
        cyc, self._cycle = self._cycle, None
        if n >= self.config.min_informative:
            dep = float(np.mean(self._dep))
            eta, exp = float(np.mean(self._eta)), float(np.mean(self._exp))
            lost = float(np.mean(self._lost))
            sd = float(np.std(self._lost, ddof=1)) if n > 1 else math.inf
            map_sd = self.config.map_sigma * float(np.mean(self._scale))
            lost_sd = math.sqrt(sd * sd / n + map_sd * map_sd)
            state = self.grade(dep, lost)
            msg = (f"cycle {cyc}: {state}: lost flow {lost * LPM:.3f} +- {lost_sd * LPM:.3f} L/min; "
                   f"eta_o {100 * eta:.1f} % vs map {100 * exp:.1f} % "
                   f"({100 * dep:+.2f} pt, band {100 * self.eff_tol:.2f} pt, {n} s informative)")
        else:
            dep = eta = exp = lost = lost_sd = math.nan
            state = "undetermined"
            msg = f"cycle {cyc}: {n} informative blocks, fewer than {self.config.min_informative}"
        self._dep, self._eta, self._exp, self._lost, self._scale = [], [], [], [], []
        self.counts[state] += 1
        if len(self.verdicts) < self.config.keep_list:
            self.verdicts.append({"cycle": cyc, "verdict": state, "departure": _r(dep, 1.0),
                                  "lost_flow_lpm": _r(lost, LPM),
                                  "lost_flow_sigma_lpm": _r(lost_sd, LPM), "informative": n})
        sev = state if state in ("warning", "alarm") else "info"
        return [VerdictEvent(self._t_last, self.actuator, "cycle_verdict", state, sev, eta, exp,
                             msg, cycle=cyc, departure=dep, informative=n,
                             lost_flow_m3_per_s=lost, lost_flow_sigma_m3_per_s=lost_sd)]

    def summary(self) -> dict:
        c = self.config
        return {"cycle_s": c.cycle_s, "eff_tol": self.eff_tol,
                "lost_flow_warning_lpm": round(c.lost_flow_warning_m3_per_s * LPM, 6),
                "lost_flow_alarm_lpm": round(c.lost_flow_alarm_m3_per_s * LPM, 6),
                **self.counts, "verdicts": self.verdicts}
