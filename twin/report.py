"""The design-point report: Tables II and III and the accumulator example, recomputed.

Each row holds the paper's published value, the value recomputed from the physics functions
(never from literals), whether the paper holds to its own rounding, and a note where it does
not. Also the figures the paper leaves out: throttling loss and system efficiency.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace


from hydrotwin.twin import physics as ph
from hydrotwin.twin.params import Params

# A published value "holds" when it equals the recomputed one to half a unit of its last printed
# digit, or within 1 %: the paper rounds its intermediates (A_p = 2.83e-3, V_t = 1.42e-3) too.
REL_TOL = 0.01


@dataclass(frozen=True)
class Row:
    key: str
    quantity: str
    unit: str
    paper: float | None
    value: float
    holds: bool | None
    note: str = ""


def _half_ulp(printed: str) -> float:
    """Half a unit of the last digit of a number as printed (``"7.9e8"`` -> 0.05e8)."""
    mant, _, exp = printed.lower().partition("e")
    decimals = len(mant.split(".")[1]) if "." in mant else 0
    return 0.5 * 10.0 ** (-decimals) * 10.0 ** (int(exp) if exp else 0)


def _holds(printed: str | None, value: float) -> bool | None:
    if printed is None:
        return None
    paper = float(printed)
    err = abs(value - paper)
    return bool(err <= _half_ulp(printed) * (1 + 1e-9) or err <= REL_TOL * abs(paper))


def design_point(p: Params) -> dict[str, float]:
    """All design-point figures in SI, from the physics functions."""
    cyl, load, fl, eff, dp = p.cylinder, p.load, p.fluid, p.efficiency, p.design
    area = float(ph.piston_area(cyl.bore_m))
    v_t = area * cyl.stroke_m
    q, pr = dp.flow_m3_per_s, dp.pressure_pa
    mg = load.mass_kg * load.gravity_m_per_s2
    v = float(ph.steady_velocity(q, area))
    eta_v, eta_m, eta_o = (float(x) for x in ph.efficiency_map(pr, eff.ref_temp_c, eff, fl))
    p_h = float(ph.hydraulic_power(q, pr))
    p_in = float(ph.input_power(p_h, eta_v, eta_m))
    p_f, p_l = (float(x) for x in ph.loss_split(p_in, eta_v, eta_m))
    p_load_static = float(ph.static_load_pressure(load.mass_kg, load.gravity_m_per_s2, area))
    p_load_moving = float(ph.static_load_pressure(load.mass_kg, load.gravity_m_per_s2, area,
                                                  cyl.damping_n_s_per_m, v))
    rate = float(ph.blocked_pressure_rate(fl.bulk_modulus_pa, v_t, q))
    k_h = float(ph.hydraulic_stiffness(fl.bulk_modulus_pa, area, v_t))
    omega = math.sqrt(k_h / load.mass_kg)
    zeta_b = cyl.damping_n_s_per_m / (2.0 * math.sqrt(k_h * load.mass_kg))
    # The leakage term of Eq. (2) adds beta C_t / V_t to the characteristic polynomial's s term.
    zeta_leak = zeta_b + fl.bulk_modulus_pa * cyl.leak_coeff_m3_per_s_pa / v_t / (2.0 * omega)
    acc = p.accumulator
    e12 = float(ph.accumulator_energy(acc.p1_pa, acc.p2_pa, acc.v1_m3, acc.gamma, acc.eta_a))
    stroke_time = cyl.stroke_m / v
    e_lower = mg * cyl.stroke_m
    literal = replace(eff, form="literal")
    _, _, eta_o_literal = ph.efficiency_map(pr, eff.ref_temp_c, literal, fl)
    return {
        "area": area, "force": pr * area, "velocity": v, "chamber_volume": v_t,
        "load_pressure": p_load_static, "load_pressure_moving": p_load_moving,
        "stroke_time": stroke_time, "pressure_rate": rate, "rise_80pct_time": 0.8 * pr / rate,
        "hydraulic_power": p_h, "input_power": p_in, "eta_v": eta_v, "eta_m": eta_m,
        "eta_o": eta_o, "eta_o_literal": float(eta_o_literal), "power_loss": p_in - p_h,
        "friction_share": p_f / (p_in - p_h), "friction_loss": p_f, "leakage_loss": p_l,
        "accumulator_energy": abs(e12), "accumulator_energy_signed": e12,
        "lowering_energy": e_lower, "lift_energy": p_h * stroke_time,
        "recoverable_share": min(abs(e12), e_lower) / (p_h * stroke_time),
        "throttling_loss": q * (pr - p_load_moving), "system_efficiency": mg * v / p_in,
        "stiffness": k_h, "omega_n": omega, "zeta": zeta_b, "zeta_leak": zeta_leak,
        "eta_o_50c": float(ph.efficiency_map(pr, 50.0, eff, fl)[2]),
        "eta_o_65c": float(ph.efficiency_map(pr, 65.0, eff, fl)[2]),
        "eta_o_200bar": float(ph.efficiency_map(200e5, eff.ref_temp_c, eff, fl)[2]),
    }


def report_rows(p: Params | None = None) -> list[Row]:
    """Rows of the design-point report (values in the row's unit)."""
    d = design_point(p or Params())
    rows: list[Row] = []

    def row(key, quantity, unit, printed, value, note_if_wrong="", note=""):
        holds = _holds(printed, value)
        text = note or (note_if_wrong if holds is False else "")
        rows.append(Row(key, quantity, unit, None if printed is None else float(printed),
                        float(value), holds, text))

    row("force_kN", "lift force F = P A_p", "kN", "50.9", d["force"] / 1e3)
    row("velocity_m_per_s", "piston velocity v = Q / A_p", "m/s", "0.265", d["velocity"])
    row("chamber_volume_m3", "chamber volume V_t = A_p L", "m3", "1.42e-3", d["chamber_volume"])
    row("load_pressure_bar", "static load pressure m g / A_p", "bar", "17.3",
        d["load_pressure"] / 1e5,
        note=f"{d['load_pressure_moving'] / 1e5:.2f} bar while lifting, with B v of Eq. (3)")
    row("stroke_time_s", "stroke time t_L = L / v", "s", "1.9", d["stroke_time"])
    row("pressure_rise_Pa_per_s", "dP/dt, piston still, Eq. (2)", "Pa/s", "7.9e8",
        d["pressure_rate"])
    row("rise_to_80pct_s", "time to 80 % of 180 bar, piston blocked", "s", "0.2",
        d["rise_80pct_time"],
        note_if_wrong="blocked it takes tens of ms; while the piston moves the chamber never "
                      "reaches it (it sits at the load pressure)")
    row("hydraulic_power_kW", "hydraulic power P_h = Q dP, Eq. (4)", "kW", "13.5",
        d["hydraulic_power"] / 1e3)
    row("input_power_kW", "input power P_in = P_h / (eta_v eta_m), Eq. (5)", "kW", "16.5",
        d["input_power"] / 1e3)
    row("overall_efficiency", "overall efficiency eta_o = eta_v eta_m, Eq. (6)", "-", "0.82",
        d["eta_o"])
    row("map_efficiency_literal", "eta_o at 180 bar / 40 C, Eqs. (8)-(9) as printed", "-", "0.82",
        d["eta_o_literal"],
        note_if_wrong=f"as printed they give {100 * d['eta_o_literal']:.1f} %; the offset reading "
                      f"(the default) gives {100 * d['eta_o']:.2f} %")
    row("power_loss_kW", "total loss P_in - P_h", "kW", "3.0", d["power_loss"] / 1e3)
    row("friction_share", "friction share (1 - eta_m) / (1 - eta_v eta_m)", "-", "0.42",
        d["friction_share"],
        note_if_wrong=f"the paper's own formula gives {d['friction_share']:.3f}, misprinted")
    row("friction_loss_kW", "friction loss P_f = P_in (1 - eta_m)", "kW", "1.26",
        d["friction_loss"] / 1e3,
        note_if_wrong=f"friction is the larger loss ({100 * d['friction_share']:.0f} %)")
    row("leakage_loss_kW", "leakage loss P_l = P_in eta_m (1 - eta_v)", "kW", "1.74",
        d["leakage_loss"] / 1e3,
        note_if_wrong=f"leakage is the smaller loss ({100 * (1 - d['friction_share']):.0f} %)")
    row("damping_ratio", "damping ratio of Eqs. (2)+(3), B alone", "-", "0.9", d["zeta"],
        note_if_wrong=f"omega_n = {d['omega_n']:.0f} rad/s; {d['zeta_leak']:.3f} with the "
                      "leakage term: lightly damped, not 0.9")
    row("accumulator_energy_kJ", "|E_rec| of Eq. (12) as written", "kJ", "2.3",
        d["accumulator_energy"] / 1e3,
        note_if_wrong=f"Eq. (12) gives {d['accumulator_energy_signed'] / 1e3:.1f} kJ (negative: "
                      "P2 < P1); more than m g L, which caps what lowering can give")
    row("lowering_energy_kJ", "potential energy of one stroke m g L", "kJ", None,
        d["lowering_energy"] / 1e3, note="the physical bound on energy recovered by lowering")
    row("recoverable_share", "recoverable share of a lift stroke, min(E, m g L) / (P_h t_L)", "-",
        "0.17", d["recoverable_share"],
        note_if_wrong=f"a lift stroke takes P_h t_L = {d['lift_energy'] / 1e3:.1f} kJ; the "
                      "paper's 17 % divides 2.3 kJ by 13.5 'kJ' (a power)")
    row("throttling_loss_kW", "directional-valve throttling Q (P - p_load)", "kW", None,
        d["throttling_loss"] / 1e3, note="left out by the paper: the largest loss of the circuit")
    row("system_efficiency", "system efficiency m g v / P_in", "-", None, d["system_efficiency"],
        note="left out by the paper: 82 % is the pump's efficiency alone")
    row("map_efficiency_50c", "eta_o at 180 bar / 50 C (offset map)", "-", None, d["eta_o_50c"])
    row("map_efficiency_65c", "eta_o at 180 bar / 65 C (offset map)", "-", None, d["eta_o_65c"])
    row("map_efficiency_200bar", "eta_o at 200 bar / 40 C (offset map)", "-", None,
        d["eta_o_200bar"])
    return rows


def rows_as_dicts(rows: list[Row]) -> list[dict]:
    return [asdict(r) for r in rows]


def format_value(x: float | None) -> str:
    if x is None:
        return "-"
    if x == 0 or 1e-3 <= abs(x) < 1e5:
        return f"{x:.4g}"
    return f"{x:.3e}"


def format_table(rows: list[Row]) -> str:
    """Plain-text table of the report."""
    head = ("key", "paper", "value", "unit", "holds", "note")
    body = [(r.key, format_value(r.paper), format_value(r.value), r.unit,
             {True: "yes", False: "NO", None: "-"}[r.holds], r.note) for r in rows]
    widths = [max(len(str(x[i])) for x in [head, *body]) for i in range(5)]
    lines = ["  ".join(str(c).ljust(w) for c, w in zip(line[:5], widths)) + "  " + line[5]
             for line in [head, *body]]
    return "\n".join(lines)


