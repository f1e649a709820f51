"""What a logged run would have cost on better circuits (pure).

Each alternative replays the recorded motion (the filter's piston velocity, the valve's phases)
and load (the measured cap pressure, the estimated payload) on another circuit:

- **load-sensing pump** (the paper's Sec. VII): a pressure-compensated variable pump holding
  ``margin_pa`` over the load while lifting and ``standby_pa`` otherwise, delivering only what
  the cylinder takes (Eq. 1's A_p v + C_t p_A) plus its control flow; its own efficiency at each
  operating point from the map, Eqs. (7)-(9) at its pressure and the oil temperature, plus a
  no-load (churning) loss; capped at the relief setting.
- **accumulator** recovering the lowering energy: in lowering, the cap's oil charges a gas
  accumulator instead of going to tank while its pressure is below the load's (Eq. 3's
  m g / A_p); during the next lift it feeds the pump's inlet, so the pump lifts the oil from the
  accumulator's pressure instead of from tank. Sized as Eq. (12) wants it: maximum pressure
  ``p_max_frac`` of the static load pressure, minimum ``1 / pressure_ratio`` of that, pre-charge
  ``precharge_frac`` of the minimum, gas volume such that one stroke's oil fits between them;
  polytropic gas (gamma of Eq. 12); the round trip loses (1 - eta_a) of what was stored.
- **unloading valve at idle**: whenever the cylinder needs no flow (valve closed or lowering)
  the pump delivers to tank through the unloader (its orifice drop at the pump's delivery),
  instead of over the relief at its cracking pressure.

Every input is the shaft energy (J); the baseline is the recorded run's measured T n.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hydrotwin.twin import physics as ph
from hydrotwin.twin.blocks import CH
from hydrotwin.twin.energy import (Balance, Trace, balance, cumulative_j, cylinder_inflow,
                                   energy_j, step_widths, theoretical_flow)
from hydrotwin.twin.params import Params


@dataclass(frozen=True)
class WhatIfConfig:
    """The alternatives' assumptions (SI)."""

    margin_pa: float = 25e5  # load-sensing margin over the load (the paper's 20-30 bar)
    standby_pa: float = 25e5  # its standby pressure with no flow demand
    control_flow_m3_per_s: float = 1.0 / 6e4  # 1 L/min: compensator and LS-line bleed
    no_load_w: float = 300.0  # churning and bearing loss of the variable pump (about 2 % of rated)
    p_max_frac: float = 0.9  # accumulator maximum pressure / static load pressure
    pressure_ratio: float = 2.0  # p_max / p_min (the paper's example: 160 / 80 bar)
    precharge_frac: float = 0.9  # pre-charge / p_min (keeps the bladder off the poppet)


@dataclass(frozen=True)
class Alternative:
    name: str
    input_j: float | None
    assumptions: str
    power_w: np.ndarray = field(repr=False, compare=False, default=None)

    def saving_pct(self, baseline_j: float | None) -> float | None:
        if self.input_j is None or not baseline_j:
            return None
        return 100.0 * (1.0 - self.input_j / baseline_j)


# -- the recorded run as a trace ------------------------------------------------------------------

def trace_from_outputs(outputs) -> Trace:
    """A ``Trace`` from the twin's ``Output`` stream of one actuator (blocks with an estimate)."""
    rows = [o for o in outputs if o.estimate is not None]
    nan = math.nan

    def mean(ch: str) -> np.ndarray:
        return np.array([o.block.mean[CH[ch]] for o in rows], dtype=float)

    def est(name: str) -> np.ndarray:
        return np.array([getattr(o.estimate, name, nan) for o in rows], dtype=float)

    return Trace(
        t_s=np.array([o.block.t_mid_s for o in rows], dtype=float),
        p_pump_pa=mean("p_pump_pa"), p_cyl_pa=mean("p_cyl_pa"),
        q_pump_m3_per_s=mean("q_pump_m3_per_s"), valve_cmd=mean("valve_cmd"),
        t_oil_c=mean("t_oil_c"), n_shaft_rad_per_s=mean("n_shaft_rad_per_s"),
        tq_shaft_nm=mean("tq_shaft_nm"), v_m_per_s=est("v_m_per_s"),
        payload_kg=est("payload_kg"), leak_coeff=est("leak_coeff"), eta_m=est("eta_m"))


# -- the alternatives -----------------------------------------------------------------------------

def _pump_eta_m(tr: Trace, params: Params) -> np.ndarray:
    """The recorded pump's mechanical efficiency: the filter's, or the map's (Eq. 9) where the
    filter has none."""
    _, em_map, _ = ph.efficiency_map(params.design.pressure_pa, np.nan_to_num(tr.t_oil_c, nan=40.0),
                                     params.efficiency, params.fluid)
    em = np.where(np.isfinite(tr.eta_m) & (tr.eta_m > 0.05), tr.eta_m, em_map)
    return np.asarray(em, dtype=float)


def _displaced_flow(tr: Trace, params: Params) -> np.ndarray:
    """D n; from the flow meter and the map's eta_v (Eq. 8) where the speed is missing."""
    q_th = theoretical_flow(tr, params)
    ev, _, _ = ph.efficiency_map(np.nan_to_num(tr.p_pump_pa), np.nan_to_num(tr.t_oil_c, nan=40.0),
                                 params.efficiency, params.fluid)
    return np.where(np.isfinite(q_th), q_th, np.nan_to_num(tr.q_pump_m3_per_s) / ev)


def load_sensing_power(tr: Trace, params: Params, cfg: WhatIfConfig) -> np.ndarray:
    """Shaft power of a load-sensing pump on the recorded cycle (W)."""
    lift = tr.lifting
    p_a = np.maximum(np.nan_to_num(tr.p_cyl_pa), 0.0)
    p_s = np.where(lift, np.minimum(p_a + cfg.margin_pa, params.relief.crack_pa), cfg.standby_pa)
    q = cylinder_inflow(tr, params) + cfg.control_flow_m3_per_s
    ev, em, _ = ph.efficiency_map(p_s, np.nan_to_num(tr.t_oil_c, nan=40.0), params.efficiency,
                                  params.fluid)
    return q * p_s / (ev * em) + cfg.no_load_w


def size_accumulator(params: Params, payload_kg: float, cfg: WhatIfConfig) -> dict:
    """Pre-charge, pressures and gas volume for one stroke of oil below the load pressure, and
    the gas work of charging it from p_min to p_max (Eq. 12 without its 1/eta_a)."""
    acc, cyl = params.accumulator, params.cylinder
    gam = acc.gamma
    p_load = float(ph.static_load_pressure(payload_kg, params.load.gravity_m_per_s2, cyl.area_m2))
    p_max = cfg.p_max_frac * p_load
    p_min = p_max / cfg.pressure_ratio
    p0 = cfg.precharge_frac * p_min
    oil = cyl.swept_volume_m3
    # gas volume V = V0 (p0 / p)^(1/gamma); oil between p_min and p_max = V(p_min) - V(p_max)
    v0 = oil / ((p0 / p_min) ** (1 / gam) - (p0 / p_max) ** (1 / gam))
    v1 = v0 * (p0 / p_min) ** (1 / gam)
    work = float(ph.accumulator_energy(p_min, p_max, v1, gam, 1.0))  # Eq. (12), eta_a = 1
    return {"p0_pa": p0, "p_min_pa": p_min, "p_max_pa": p_max, "v0_m3": v0, "v1_m3": v1,
            "oil_m3": oil, "gamma": gam, "stroke_work_j": work, "eta_a": acc.eta_a}


def accumulator_power(tr: Trace, params: Params, cfg: WhatIfConfig,
                      baseline_w: np.ndarray) -> tuple[np.ndarray, dict]:
    """Shaft power of the recorded circuit with a lowering-energy accumulator (W), and its size.

    Charging: while lowering, the cap's flow A_p |v| enters the gas while p_gas < p_A (the load
    can push it in); the gas stores p_gas dV. Discharging: while lifting, the pump draws D n from
    the accumulator until it is back at p_min; the shaft saves eta_a p_gas dV / eta_m.
    """
    m = float(np.nanmedian(tr.payload_kg)) if np.isfinite(tr.payload_kg).any() else params.load.mass_kg
    size = size_accumulator(params, m, cfg)
    gam, v1, p_min, eta_a = size["gamma"], size["v1_m3"], size["p_min_pa"], size["eta_a"]
    area = params.cylinder.area_m2
    dt = step_widths(tr.t_s)
    q_th = _displaced_flow(tr, params)
    em = _pump_eta_m(tr, params)
    p_a = np.nan_to_num(tr.p_cyl_pa)
    v = np.nan_to_num(tr.v_m_per_s)
    lower, lift = tr.lowering, tr.lifting
    saved = np.zeros(len(tr))
    oil = 0.0  # oil stored above p_min's volume
    for i in range(len(tr)):
        p_gas = p_min * (v1 / (v1 - oil)) ** gam
        if lower[i] and oil < size["oil_m3"] and p_gas < p_a[i]:
            dv = min(area * -v[i] * dt[i], size["oil_m3"] - oil)
            oil += dv
        elif lift[i] and oil > 0.0 and dt[i] > 0:
            dv = min(np.nan_to_num(q_th[i]) * dt[i], oil)
            # gas work returned over dv (polytropic, exact for the step)
            p_after = p_min * (v1 / (v1 - (oil - dv))) ** gam
            work = (p_gas * (v1 - oil) - p_after * (v1 - oil + dv)) / (gam - 1.0)
            oil -= dv
            saved[i] = eta_a * work / em[i] / dt[i]
    return np.maximum(baseline_w - saved, 0.0), size


def unloader_drop(q_m3_per_s, params: Params) -> np.ndarray:
    """Pressure across the unloading valve at flow q (turbulent orifice, the valve's C_d)."""
    k = params.valve.discharge_coeff * params.unloader.area_m2 * math.sqrt(2.0 / params.fluid.density_kg_per_m3)
    return (np.asarray(q_m3_per_s, dtype=float) / k) ** 2


def unloading_power(tr: Trace, params: Params, baseline_w: np.ndarray) -> np.ndarray:
    """Shaft power with the pump unloaded whenever the cylinder takes no flow (W): the pump's
    torque D p_u / (2 pi eta_m) at the unloader's drop p_u (Eq. 5 on the shaft)."""
    idle = ~tr.lifting
    q_th = _displaced_flow(tr, params)
    p_u = unloader_drop(q_th, params)  # the pump's whole delivery, near D n at a few bar
    p_idle = np.nan_to_num(q_th * p_u / _pump_eta_m(tr, params))
    return np.where(idle, np.minimum(p_idle, np.nan_to_num(baseline_w, nan=np.inf)), baseline_w)


# -- the whole analysis ---------------------------------------------------------------------------

@dataclass(frozen=True)
class WhatIf:
    balance: Balance
    alternatives: tuple[Alternative, ...]
    t_s: np.ndarray
    accumulator: dict

    def as_dict(self) -> dict:
        """The JSON document of ``hydrotwin whatif --json`` (energies in kJ)."""
        b = self.balance

        def kj(x):
            return None if x is None else round(x / 1e3, 3)

        base = b.input_j
        return {
            "duration_s": round(b.duration_s, 3),
            "input_energy_kJ": kj(base),
            "useful_work_kJ": kj(b.useful_j),
            "losses": {k: kj(v) for k, v in b.losses_j.items()},
            "unaccounted_kJ": kj(b.residual_j),
            "balance_closure_pct": None if b.closure is None else round(100 * b.closure, 3),
            "lowering_energy_kJ": kj(b.lowering_j),
            "missing": list(b.missing),
            "alternatives": [
                {"name": a.name, "input_energy_kJ": kj(a.input_j),
                 "saving_pct": (None if a.saving_pct(base) is None else round(a.saving_pct(base), 2)),
                 "assumptions": a.assumptions} for a in self.alternatives],
            "accumulator_size": {"precharge_bar": round(self.accumulator["p0_pa"] / 1e5, 2),
                                 "p_min_bar": round(self.accumulator["p_min_pa"] / 1e5, 2),
                                 "p_max_bar": round(self.accumulator["p_max_pa"] / 1e5, 2),
                                 "gas_volume_L": round(self.accumulator["v0_m3"] * 1e3, 3),
                                 "stroke_work_kJ": round(self.accumulator["stroke_work_j"] / 1e3, 4)},
        }

    def cumulative_kj(self) -> dict[str, np.ndarray]:
        """Energy over time (kJ) of the recording and each alternative, for the dashboard."""
        out = {}
        if "input" in self.balance.power_w:
            out["recorded"] = cumulative_j(self.balance.power_w["input"], self.t_s) / 1e3
        for a in self.alternatives:
            if a.input_j is not None:
                out[a.name] = cumulative_j(a.power_w, self.t_s) / 1e3
        return out


def what_if(tr: Trace, params: Params, cfg: WhatIfConfig | None = None) -> WhatIf:
    """The recorded run's balance and the three alternatives on its duty cycle."""
    cfg = cfg or WhatIfConfig()
    b = balance(tr, params)
    t = tr.t_s
    alts = []
    p_ls = load_sensing_power(tr, params, cfg)
    alts.append(Alternative(
        "load-sensing pump", energy_j(p_ls, t),
        f"variable pump at the load + {cfg.margin_pa / 1e5:.0f} bar while lifting, "
        f"{cfg.standby_pa / 1e5:.0f} bar standby otherwise; delivers A_p v + C_t p_A + "
        f"{cfg.control_flow_m3_per_s * 6e4:.1f} L/min control flow; eta_v, eta_m from Eqs. (7)-(9) "
        f"at its pressure and the oil temperature; {cfg.no_load_w:.0f} W no-load loss", p_ls))
    base_w = b.power_w.get("input")
    if base_w is not None:
        p_acc, size = accumulator_power(tr, params, cfg, base_w)
        p_unl = unloading_power(tr, params, base_w)
    else:
        m = float(np.nanmedian(tr.payload_kg)) if np.isfinite(tr.payload_kg).any() else params.load.mass_kg
        size = size_accumulator(params, m, cfg)
        p_acc = p_unl = None
    alts.append(Alternative(
        "accumulator (lowering energy recovery)", None if p_acc is None else energy_j(p_acc, t),
        f"recorded circuit plus a gas accumulator charged by lowering: pre-charge "
        f"{size['p0_pa'] / 1e5:.1f} bar, {size['p_min_pa'] / 1e5:.1f}-{size['p_max_pa'] / 1e5:.1f} bar "
        f"({100 * cfg.p_max_frac:.0f} % of the static load pressure, ratio {cfg.pressure_ratio:g}), "
        f"gas volume {size['v0_m3'] * 1e3:.2f} L for one stroke ({size['oil_m3'] * 1e3:.2f} L of oil); "
        f"gamma {size['gamma']:g}, Eq. (12) work {size['stroke_work_j'] / 1e3:.2f} kJ a stroke; "
        f"round trip eta_a {size['eta_a']:g}; discharged into the pump's inlet while lifting",
        p_acc))
    q_des = params.pump.theoretical_flow_m3_per_s
    alts.append(Alternative(
        "unloading valve at idle", None if p_unl is None else energy_j(p_unl, t),
        f"recorded circuit; whenever the cylinder takes no flow (valve closed or lowering) the "
        f"pump goes to tank through the unloader ({float(unloader_drop(q_des, params)) / 1e5:.1f} bar at "
        f"{q_des * 6e4:.1f} L/min) instead of over the relief; switching transients neglected",
        p_unl))
    return WhatIf(b, tuple(alts), t, size)

