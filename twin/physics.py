"""The paper's physics, Eqs. (1)-(9) and (12), as pure vectorised numpy functions.

All arguments are SI (Pa gauge, m, m3/s, kg, N) except temperatures in C; every function
accepts scalars or arrays and broadcasts. Where the code departs from the paper the docstring
says so and why (see ``../shared/seed/NOTES.md``).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from hydrotwin.twin.params import EfficiencyMap, Fluid

ETA_FLOOR = 1e-6  # eta is clipped to (0, 1]: a map evaluated far outside its range stays usable


def piston_area(bore_m: ArrayLike) -> np.ndarray:
    """A_p = pi d^2 / 4 (Table I)."""
    return np.pi * np.asarray(bore_m, dtype=float) ** 2 / 4.0


def flow_continuity(area_m2, velocity_m_per_s, leak_coeff_m3_per_s_pa, dp_pa) -> np.ndarray:
    """Eq. (1): Q = A_p xdot + C_t dP, the flow a chamber consumes."""
    return (np.asarray(area_m2) * np.asarray(velocity_m_per_s)
            + np.asarray(leak_coeff_m3_per_s_pa) * np.asarray(dp_pa))


def pressure_rate(bulk_modulus_pa, volume_m3, flow_m3_per_s, area_m2, velocity_m_per_s,
                  leak_coeff_m3_per_s_pa=0.0, dp_pa=0.0) -> np.ndarray:
    """Eq. (2): d(dP)/dt = beta_e / V_t (Q - A_p xdot - C_t dP).

    Departs from the paper: the leakage term C_t dP that Eq. (1) has is included (the paper's
    Eq. (2) drops it, so its continuity and pressure equations disagree).
    """
    return (np.asarray(bulk_modulus_pa) / np.asarray(volume_m3)
            * (np.asarray(flow_m3_per_s) - np.asarray(area_m2) * np.asarray(velocity_m_per_s)
               - np.asarray(leak_coeff_m3_per_s_pa) * np.asarray(dp_pa)))


def acceleration(mass_kg, area_m2, dp_pa, load_force_n, damping_n_s_per_m,
                 velocity_m_per_s) -> np.ndarray:
    """Eq. (3): m xddot = A_p dP - W - B xdot, solved for xddot."""
    return (np.asarray(area_m2) * np.asarray(dp_pa) - np.asarray(load_force_n)
            - np.asarray(damping_n_s_per_m) * np.asarray(velocity_m_per_s)) / np.asarray(mass_kg)


def hydraulic_power(flow_m3_per_s, dp_pa) -> np.ndarray:
    """Eq. (4): P_h = Q dP."""
    return np.asarray(flow_m3_per_s) * np.asarray(dp_pa)


def input_power(hydraulic_power_w, eta_v, eta_m) -> np.ndarray:
    """Eq. (5): P_in = P_h / (eta_v eta_m)."""
    return np.asarray(hydraulic_power_w) / (np.asarray(eta_v) * np.asarray(eta_m))


def overall_efficiency(eta_v, eta_m) -> np.ndarray:
    """Eq. (6): eta_o = eta_v eta_m."""
    return np.asarray(eta_v) * np.asarray(eta_m)


def viscosity(temp_c, mu0_pa_s, alpha_per_c, t0_c) -> np.ndarray:
    """Eq. (7): mu(T) = mu_0 exp(-alpha (T - T_0))."""
    return np.asarray(mu0_pa_s) * np.exp(-np.asarray(alpha_per_c) * (np.asarray(temp_c) - t0_c))


def viscosity_ratio(temp_c, fluid: Fluid, ref_temp_c: float | None = None) -> np.ndarray:
    """mu(T) / mu(T_ref) from Eq. (7); T_ref defaults to the fluid's T_0."""
    t_ref = fluid.viscosity_ref_temp_c if ref_temp_c is None else ref_temp_c
    return np.exp(-fluid.alpha_per_c * (np.asarray(temp_c, dtype=float) - t_ref))


def volumetric_efficiency(dp_pa, temp_c, emap: EfficiencyMap) -> np.ndarray:
    """Eq. (8): eta_v = eta_v0 (1 - k_p dP/P_rated)(1 - k_T (T - T_ref)), clipped to (0, 1].

    ``emap.form == "offset"`` (default) measures pressure from the reference point,
    (dP - p_ref)/P_rated, so eta_v = eta_v0 at 180 bar / 40 C as the paper's text says;
    ``"literal"`` is Eq. (8) as printed.
    """
    dp = np.asarray(dp_pa, dtype=float)
    p_term = dp - emap.ref_pa if emap.form == "offset" else dp
    eta = (emap.eta_v0 * (1.0 - emap.k_p * p_term / emap.rated_pa)
           * (1.0 - emap.k_temp * (np.asarray(temp_c, dtype=float) - emap.ref_temp_c)))
    return np.clip(eta, ETA_FLOOR, 1.0)


def mechanical_efficiency(mu_ratio, emap: EfficiencyMap) -> np.ndarray:
    """Eq. (9): eta_m = eta_m0 (1 - k_mu mu/mu_ref), clipped to (0, 1].

    ``"offset"`` (default) uses (mu/mu_ref - 1) so eta_m = eta_m0 at the reference viscosity;
    ``"literal"`` is Eq. (9) as printed.
    """
    r = np.asarray(mu_ratio, dtype=float)
    term = r - 1.0 if emap.form == "offset" else r
    return np.clip(emap.eta_m0 * (1.0 - emap.k_mu * term), ETA_FLOOR, 1.0)


def efficiency_map(dp_pa, temp_c, emap: EfficiencyMap, fluid: Fluid):
    """Eqs. (7)-(9) and (6): (eta_v, eta_m, eta_o) at pump pressure dP and oil temperature T.

    mu_ref is mu(T_ref) of the map (40 C), from Eq. (7).
    """
    eta_v = volumetric_efficiency(dp_pa, temp_c, emap)
    eta_m = mechanical_efficiency(viscosity_ratio(temp_c, fluid, emap.ref_temp_c), emap)
    return eta_v, eta_m, overall_efficiency(eta_v, eta_m)


def overall_efficiency_at(dp_pa: float, temp_c: float, emap: EfficiencyMap, fluid: Fluid) -> float:
    """eta_o of ``efficiency_map`` (Eqs. 7-9, 6) at one point, in scalar math: the monitor asks
    it once per 20 ms block, where numpy's per-call cost on 0-d arrays is most of the work."""
    if not (math.isfinite(dp_pa) and math.isfinite(temp_c)):
        return float(efficiency_map(dp_pa, temp_c, emap, fluid)[2])  # nan/inf as numpy has it
    p_term = dp_pa - emap.ref_pa if emap.form == "offset" else dp_pa
    eta_v = emap.eta_v0 * (1.0 - emap.k_p * p_term / emap.rated_pa) * (1.0 - emap.k_temp * (temp_c - emap.ref_temp_c))
    r = math.exp(-fluid.alpha_per_c * (temp_c - emap.ref_temp_c))
    eta_m = emap.eta_m0 * (1.0 - emap.k_mu * (r - 1.0 if emap.form == "offset" else r))
    return min(max(eta_v, ETA_FLOOR), 1.0) * min(max(eta_m, ETA_FLOOR), 1.0)


def loss_split(input_power_w, eta_v, eta_m):
    """Split P_in - P_h into friction and leakage (Table III, done correctly).

    Friction acts first on the shaft: P_f = P_in (1 - eta_m); leakage loses a share of what is
    left: P_l = P_in eta_m (1 - eta_v). P_f + P_l = P_in (1 - eta_v eta_m). The paper's share
    (1 - eta_m)/(1 - eta_v eta_m) = 0.661 is misprinted as 0.42, which swaps the two.
    """
    p_in = np.asarray(input_power_w)
    eta_m = np.asarray(eta_m)
    return p_in * (1.0 - eta_m), p_in * eta_m * (1.0 - np.asarray(eta_v))


def accumulator_energy(p1_pa, p2_pa, v1_m3, gamma, eta_a) -> np.ndarray:
    """Eq. (12) as written: E = P1 V1 / (eta_a (gamma - 1)) [(P2/P1)^((gamma-1)/gamma) - 1].

    Negative when P2 < P1 (gas expanding, energy given back); the report shows its magnitude.
    """
    p1 = np.asarray(p1_pa, dtype=float)
    g = np.asarray(gamma, dtype=float)
    return (p1 * np.asarray(v1_m3) / (np.asarray(eta_a) * (g - 1.0))
            * ((np.asarray(p2_pa) / p1) ** ((g - 1.0) / g) - 1.0))


def orifice_flow(discharge_coeff, area_m2, dp_pa, density_kg_per_m3, laminar_dp_pa=0.0):
    """Turbulent orifice Q = C_d A sqrt(2 |dp| / rho) sign(dp), regularised near dp = 0.

    Below ``laminar_dp_pa`` the flow is linear in dp with the slope that makes Q and dQ/ddp
    continuous enough for an implicit solver (the square root's slope is infinite at 0).
    Not one of the paper's equations: the directional valve of NOTES.md's circuit.
    """
    dp = np.asarray(dp_pa, dtype=float)
    k = np.asarray(discharge_coeff) * np.asarray(area_m2) * np.sqrt(2.0 / np.asarray(density_kg_per_m3))
    if np.all(np.asarray(laminar_dp_pa) <= 0):
        return k * np.sign(dp) * np.sqrt(np.abs(dp))
    d0 = np.asarray(laminar_dp_pa, dtype=float)
    a = np.abs(dp)
    # smooth blend: sqrt(a) * a / sqrt(a^2 + d0^2) ~ a/sqrt(d0) near 0, sqrt(a) far away
    return k * np.sign(dp) * a / np.sqrt(np.sqrt(a * a + d0 * d0))


def static_load_pressure(mass_kg, gravity_m_per_s2, area_m2, damping_n_s_per_m=0.0,
                         velocity_m_per_s=0.0) -> np.ndarray:
    """Steady Eq. (3) (xddot = 0): dP = (m g + B v) / A_p."""
    return ((np.asarray(mass_kg) * np.asarray(gravity_m_per_s2)
             + np.asarray(damping_n_s_per_m) * np.asarray(velocity_m_per_s)) / np.asarray(area_m2))


def steady_velocity(flow_m3_per_s, area_m2, leak_coeff_m3_per_s_pa=0.0, dp_pa=0.0) -> np.ndarray:
    """Steady Eq. (1) solved for xdot: (Q - C_t dP) / A_p."""
    return (np.asarray(flow_m3_per_s) - np.asarray(leak_coeff_m3_per_s_pa) * np.asarray(dp_pa)) / np.asarray(area_m2)


def blocked_pressure_rate(bulk_modulus_pa, volume_m3, flow_m3_per_s) -> np.ndarray:
    """Eq. (2) with the piston still and no leakage: beta_e Q / V_t (the paper's 7.9e8 Pa/s)."""
    return np.asarray(bulk_modulus_pa) * np.asarray(flow_m3_per_s) / np.asarray(volume_m3)


def hydraulic_stiffness(bulk_modulus_pa, area_m2, volume_m3) -> np.ndarray:
    """k_h = beta_e A_p^2 / V_t from Eqs. (2)+(3) (NOTES.md: 8.46e6 N/m)."""
    return np.asarray(bulk_modulus_pa) * np.asarray(area_m2) ** 2 / np.asarray(volume_m3)
