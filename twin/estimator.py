"""Extended Kalman filter around the circuit physics, run on blocks of samples.

State vector ``x`` (``STATE`` gives the names):

====  ==========  ==================================================================
 i    name        meaning, unit
====  ==========  ==================================================================
 0    x_m         piston position from the bottom end stop, m
 1    v           piston velocity, m/s
 2    a           piston acceleration, m/s^2 (white-jerk kinematics)
 3    payload     load mass m of Eq. (3), kg (slow random walk; re-opened as the piston
                  leaves an end stop, where a load is not weighed and may change)
 4    ln_ct40     ln of the cylinder leakage coefficient C_t referred to 40 C,
                  ln(m3/(s Pa)) (random walk; the log keeps C_t positive)
 5    ln_cp40     ln of the pump leakage coefficient C_p referred to 40 C (random walk)
 6    eta_m       pump mechanical efficiency (random walk)
 7    flow_gain   gain of the pump flow meter (random walk, near 1)
====  ==========  ==================================================================

Inputs (known each block): valve command (which equations apply), shaft speed n (theoretical
pump flow Q_th = D n), oil temperature T (viscosity ratio of Eq. (7): C(T) = C_40 mu(40)/mu(T)),
pump pressure p_s (pump leakage and shaft torque).

Measurements ``z`` (block means, noise variance divided by the number of readings), applied one
at a time so each has its own innovation gate:

1. position            z_x  = x + v d + a d^2/2  (d: the readings' mean time after the block's)
2. cap pressure        z_pA = (m (g + a) + B v) / A_p                     Eq. (3)
3. pump flow           z_q  = g_q (Q_th - C_p(T) p_s)                     pump, eta_v = Q_p/Q_th
4. shaft torque        z_tq = D p_s / (2 pi eta_m)                        Eq. (5) on the shaft
5. continuity (hold)   0    = Q_A - A_p v - C_t(T) p_A - V(x)/beta dp_A/dt Eqs. (1)+(2)
6. delivery (lift)     0    = Q_th - C_p(T) p_s - A_p v - C_t(T) p_A
                              - V_s/beta dp_s/dt - V(x)/beta dp_A/dt       Eqs. (1)+(2), pump line

Equation 5 is used only while the valve is closed (Q_A = 0: the piston hangs on its trapped oil,
creeps at C_t p_A / A_p, or decays in pressure against a stop): the trapped-oil holds measure
the cylinder's leakage, immune to the flow meter. In such a hold, off the stops, the piston's
kinematics are tight (``jerk_psd_hold``: it creeps at C_t p_A / A_p, whose change is as slow as
the trapped pressure's): with the lifting phases' loose white-jerk model the continuity
equation moved the speed instead of C_t, and a hold taught C_t the less the longer the blocks
(a 20x seal step at 100 Hz in 100 ms blocks was not alarmed at all). Equation 5 is taken over
the dp/dt window as a whole, with the window's mean speed from its positions (their slope, at
the window's centre with its dp/dt and mean pressure; ``speed_from_positions``): the
trapped oil's content A_p x + V/beta p_A changes by the leak alone. Even the hold's tight
kinematic model leaves the filter's speed uncertain by more than the leak flow at a machine's
100 Hz (the continuity readings then moved v more than C_t, and C_t lagged a wearing seal with
a sigma that claimed better), and a window's slope of 20 position readings or more pins it.
A hold that rings (a heavy load swinging on its oil column: the dp/dt window's pressure
scatters about its line beyond its noise, ``RINGING_VAR_RATIO``) is not settled: loose
kinematics, and the window's speed all the more (the swing trades displacement for
compression), except within ``stop_margin_m`` of a stop, where a window that is no line is the
piston meeting it. Near a stop otherwise, the filter's speed.

Equation 6 is used while lifting with the relief shut (pump pressure more than
``relief_margin_pa`` below cracking, valve open and settled, piston off the stops): then the
pump's whole delivery reaches the cylinder, so the piston's speed measures the pump's leakage
independently of the flow meter (NOTES.md), and with it the cylinder's (C_t p_A); its speed,
as in a hold, is the window's positions' slope (with the filter's loose kinematics of a moving
piston, a seal's share of the delivery went to the speed: at 100 Hz a 20x step was seen 3.5 s
later, at the hold after the lift). On a circuit whose relief is open while lifting
(our default bench lifts at 179 bar against 180) it is not used: the relief flow is unmeasured.

The lowering (valve open to tank, settled, off the stops) is a witness of the cylinder too: the
cap's oil leaves through the valve's orifice, Q = K(u) sqrt(p_A - p_T), and a leaking seal lets
more out, so the piston comes down faster than the orifice passes. Its conductance K per valve
command is learned in the opening period; afterwards a lowering that passes clearly more (beyond
K's scatter and twice the leak flow already known) for ``gate_reset_s`` re-initialises C_t from
the excess (``_valve_witness``; a single-cause test like those below, not an EKF update: K is not a
state). On a circuit that lifts against an open relief and ends its lowering on the bottom stop
this is what sees a seal that fails while the piston comes down, a cycle before the next hold.
A lift against the open relief is the same witness the other way round (``lift_witness``): the
orifice passes K(u) sqrt(p_s - p_A) from the pump line into the cap whatever the relief takes,
and a leaking seal takes part of it past the piston, which rises on less (K learned per command
apart from the lowering's, by the command's sign); it sees a seal that fails while the piston
sits on the bottom stop, before the next hold. Both take the piston's speed from the window's
positions (their slope), not from the filter's speed: that one also answers to the cap
pressure's force balance, and at a machine's 100 Hz, after a payload change, it lagged the
piston by 14 % for a whole lift, which read as a leaking seal.

Which part changed, while lifting: the meter reads the pump's delivery g_q Q_p, the piston reads
what reaches the cylinder, Q_p - C_t p_A. A worn pump lowers both; a leaking seal only the
piston; a drifting meter only the meter. Between lifts, at pressure (the paper's circuit
pumping over its relief while the valve is closed), the meter's reading cannot tell a wearing
pump from a drifting meter, and the next lift's piston can. Until then the reading goes to the
pump: the gain is a consider state as in case (c) below, taken as known with its uncertainty
kept in ``_Ph``, so eta_v follows a wearing pump instead of lagging it by a cycle (the gain
following the meter between lifts had taken up to a cycle's wear), and the next lift learns the
gain with the actual covariance. A meter's fault is faster than any wear: a move of C_p since
the last separation beyond its random walk (``q_ln_cp``, judged at the gate) is handed to the
gain with its variance re-opened (``_fast_move``), and a run of the meter's readings on one
side (``meter_run_sigma``, judged by the estimate's own covariance) releases the gain to learn
the step at once. Only where a reading itself separates (low pressure) may the gain follow the
meter quickly (``flow_gain_track_per_sqrt_s``: a drift is the meter's own, flagged against the
baseline); during a lift it stays put, so the meter pins the delivery. A linear filter splits a sudden gap
by prior variances, which favour "pump worse and meter higher" over a small seal leak's log
coefficient; so two single-cause tests decide instead: when Eq. (6) disagrees for ``gate_reset_s``
(``_delivery_reset``) and at the end of each lift (``_end_of_lift``), the cause nearer to
what the meter saw wins, and a cylinder leak re-initialises C_t from the missing flow. Pumps and
seals wear but do not heal: ``leak_floor_after_s`` into the run, the leakage coefficients
learned so far (less 3 sigma) become floors, so a meter reading high is never taken for a pump
that improved.

What is observable depends on the circuit (``flow_separation`` of each estimate says which
applies): pump leakage C_p and the flow meter's gain g_q enter the meter's reading as a product,
so they are told apart only by (a) the piston (Eq. 6), (b) meter readings at low pump pressure
(below ``low_p_pa``: an unloaded idle or an open-centre valve, where the leakage vanishes), or
(c) nothing but the meter's class: the gain's prior (``flow_class``, 1 sigma) and its slow random
walk (``flow_gain_drift_per_sqrt_h``). In case (c) ("none": no unloading, closed centre, lift
near the relief) eta_v is known only to about the meter's class, and its sigma says so. The gain
is then a consider parameter of the meter's update, held as two covariances (the covariance
analysis of a suboptimal filter: Gelb, Applied Optimal Estimation, ch. 7). The estimate and
``P`` take the gain as known (its column of H zeroed, its gain and variance kept), so C_p
averages the meter over its pressures. Beside them ``_Ph``, the actual error covariance of
that estimate, propagates through the same gains with the meter's true dependence on the gain
(the Joseph form of a non-optimal K): C_p's variance and its correlation with the gain keep the
gain's class. Sigmas are read from ``_Ph``, and the gate judges an innovation by it. When the
piston or an idle separates them again, ``_Ph`` becomes ``P``, so the separating reading moves
the gain and C_p together along what the meter alone left undecided. (A single Schmidt
covariance gives the same sigma, but its gain for C_p then stays large and C_p follows the
meter from pressure to pressure: eta_v off by up to twice the meter's class.)

Departure from the paper: Eq. (2) carries the leakage term; eta_v and eta_m are estimated from
the pump's own flow and torque rather than taken from the Eqs. (8)-(9) map, which is what the
envelope monitor compares them against.

Robustness: Joseph-form updates keep P symmetric positive definite; an innovation whose
normalised square exceeds ``gate`` is rejected (spikes), unless consecutive ones are for
``gate_reset_s``, which means the plant changed (a seal failed): then the states it informs get their
variance re-inflated and the measurement is taken. Dropped or faulty channels skip their
update (predict-only); values are clamped to physical ranges; never NaN in the state. A reading
that disagrees persistently re-opens the states it informs; the flow meter's re-opens only its
gain when the piston or a low-pressure phase pins the pump leakage (a drifting meter is then
followed as the meter, and flagged by the monitor, not taken for pump wear). For the meter,
whose gain is held during a lift, a run of ``gate_reset_s`` readings beyond ``meter_run_sigma``
on one side is as persistent as a run beyond the gate: a step below the gate is no spike.

Reported sigmas are the filter's plus the sensors' class (systematic errors a block average does
not reduce: ``class_*``). An estimate whose sigma exceeds ``unknown_sigma`` is NaN ("unknown",
null in a summary), e.g. eta_v while neither the meter nor the piston has said anything for long.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, fields

import numpy as np

from hydrotwin.twin import ekf_kernels
from hydrotwin.twin.blocks import CH, Block
from hydrotwin.twin.params import Params
from hydrotwin.twin.units import NO_UNIT

STATE = ("x_m", "v", "a", "payload", "ln_ct40", "ln_cp40", "eta_m", "flow_gain")
IX, IV, IA, IM, ICT, ICP, IEM, IG = range(8)
MEAS = ("stop", "x", "p_cyl", "q_pump", "tq_shaft", "continuity", "delivery")
SEPARATIONS = ("piston", "low_pressure", "piston+low_pressure", "none")
# readings outside these (SI, SENSORS order) are physically impossible: treated as missing
PLAUSIBLE_LO = np.array([-1.5e5, -1.5e5, -1.5e5, -0.1, -1.0, -1.5, -60.0, -1.0, -1e5])
PLAUSIBLE_HI = np.array([1e8, 1e8, 1e8, 10.0, 1.0, 1.5, 200.0, 2000.0, 1e5])
# the range each state is clamped to (payload >= 0, leak coefficients 1e-15..1e-9, eta_m, gain)
X_LO = np.array([-np.inf, -np.inf, -np.inf, 0.0, math.log(1e-15), math.log(1e-15), 0.05, 0.5])
X_HI = np.array([np.inf, np.inf, np.inf, 1e6, math.log(1e-9), math.log(1e-9), 1.0, 1.5])
# variance a state is re-opened to when its measurement disagrees persistently
RESET_VAR = {IX: 1e-4, IV: 0.1, IA: 10.0, IM: 300.0**2, ICT: 1.0**2, ICP: 1.0**2,
             IEM: 0.05**2, IG: 0.02**2}
_NO_ROW = np.zeros(8)  # the H passed with a reading of one state (H = e_j): never read
# a dp/dt window whose scatter about its line exceeds this many times its noise variance is no
# line: chi-square per degree of freedom of 4 over a window of at least 2 (p < 2 %)
RINGING_VAR_RATIO = 4.0
# the block arrays' channels (SENSORS order), looked up once
C_X, C_PCYL, C_PPUMP = CH["x_m"], CH["p_cyl_pa"], CH["p_pump_pa"]
C_Q, C_TQ, C_TOIL = CH["q_pump_m3_per_s"], CH["tq_shaft_nm"], CH["t_oil_c"]
C_N, C_VALVE = CH["n_shaft_rad_per_s"], CH["valve_cmd"]
C_PTANK = CH["p_tank_pa"]
PLAUSIBLE = tuple(zip(PLAUSIBLE_LO.tolist(), PLAUSIBLE_HI.tolist()))  # (lo, hi) per channel


# -- measurement models: each returns h(x) and its Jacobian row dh/dx --------------------------
# (x: the state, any sequence of floats; the filter passes a list: Python floats are cheaper
# than numpy's scalars)

def h_cap_pressure(x: Sequence[float], area: float, g: float, damping: float) -> tuple[float, np.ndarray]:
    """Eq. (3) solved for the cap pressure: (m (g + a) + B v) / A_p."""
    H = np.zeros(8)
    H[IV] = damping / area
    H[IA] = x[IM] / area
    H[IM] = (g + x[IA]) / area
    return (x[IM] * (g + x[IA]) + damping * x[IV]) / area, H


def h_pump_flow(x: Sequence[float], d_per_rad: float, n_rad: float, p_s: float,
                r_mu: float) -> tuple[float, np.ndarray]:
    """The flow meter: g_q (D n - C_p(T) p_s), C_p(T) = exp(ln C_p40) mu(40)/mu(T) (Eq. 7)."""
    cp = math.exp(x[ICP]) * r_mu
    q_p = d_per_rad * n_rad - cp * p_s
    H = np.zeros(8)
    H[ICP] = -x[IG] * cp * p_s
    H[IG] = q_p
    return x[IG] * q_p, H


def h_torque(x: Sequence[float], d_per_rad: float, p_s: float) -> tuple[float, np.ndarray]:
    """Shaft torque of Eq. (5): P_in = P_h/(eta_v eta_m) with P_h = Q_p p_s, so T = D p_s / (2 pi eta_m)."""
    em = x[IEM]
    H = np.zeros(8)
    H[IEM] = -d_per_rad * p_s / (em * em)
    return d_per_rad * p_s / em, H


def h_continuity(x: Sequence[float], area: float, dead_volume: float, beta: float, r_mu: float,
                 p_a: float, dpdt: float) -> tuple[float, np.ndarray]:
    """Eqs. (1)+(2) with the valve closed (Q_A = 0): 0 = -A_p v - C_t(T) p_A - V(x)/beta dp_A/dt."""
    ct = math.exp(x[ICT]) * r_mu
    vol = dead_volume + area * x[IX]
    H = np.zeros(8)
    H[IX] = -area / beta * dpdt
    H[IV] = -area
    H[ICT] = -ct * p_a
    return -area * x[IV] - ct * p_a - vol / beta * dpdt, H


def h_delivery(x: Sequence[float], area: float, dead_volume: float, line_volume: float, beta: float,
               r_mu: float, q_th: float, p_s: float, p_a: float, dps_dt: float,
               dpa_dt: float) -> tuple[float, np.ndarray]:
    """Eqs. (1)+(2) on the pump line while lifting with the relief shut: everything the pump
    delivers, Q_th - C_p(T) p_s, enters the cap chamber and moves the piston:
    0 = Q_th - C_p p_s - A_p v - C_t p_A - V_s/beta dp_s/dt - V(x)/beta dp_A/dt."""
    cp = math.exp(x[ICP]) * r_mu
    ct = math.exp(x[ICT]) * r_mu
    vol = dead_volume + area * x[IX]
    H = np.zeros(8)
    H[IX] = -area / beta * dpa_dt
    H[IV] = -area
    H[ICT] = -ct * p_a
    H[ICP] = -cp * p_s
    return (q_th - cp * p_s - area * x[IV] - ct * p_a - line_volume / beta * dps_dt
            - vol / beta * dpa_dt), H


Window = tuple  # (times, values, count): float arrays of n, oldest first, and an int64 array of 1


def _window(n: int) -> Window:
    """An empty window of ``n`` blocks (``ekf_numpy.window_push``'s layout)."""
    return np.zeros(n), np.zeros(n), np.zeros(1, dtype=np.int64)


def _blocks_in(duration_s: float, block_s: float, least: int) -> int:
    """A window of ``duration_s`` in blocks of ``block_s`` (rounded; at least ``least``)."""
    return max(least, int(round(duration_s / block_s)))


def _meter_says_cylinder(meter_change: float, g_lost: float) -> bool:
    """The piston missed a flow whose meter-side image is ``g_lost`` (g times the lost flow);
    the meter changed by ``meter_change``. A pump that lost it is read short by ``g_lost``, a
    cylinder that lost it leaves the meter unchanged: True if the meter is nearer the latter."""
    return abs(meter_change) < abs(meter_change + g_lost)


@dataclass(frozen=True)
class EstimatorConfig:
    """Noise levels (1 sigma, SI) of the sensors and process; defaults match a 1 %-class bench."""

    sigma_x_m: float = 0.05e-3
    sigma_p_pa: float = 0.625e5  # 0.25 % of 250 bar
    sigma_q_rel: float = 0.01
    sigma_tq_nm: float = 0.2
    sigma_n_rad_per_s: float = 0.1
    sigma_p_model_pa: float = 0.2e5  # seal friction and the like, not in Eq. (3)
    sigma_cont_m3_per_s: float = 2e-8  # continuity model error while the valve is closed
    jerk_psd: float = 500.0  # (m/s^3)^2 / Hz
    # ... while the valve is closed and settled, off the stops: the piston creeps at
    # C_t p_A / A_p, its speed changes only as slowly as the trapped pressure (the holds are what measure
    # C_t: a loose kinematic model there lets the continuity equation move v instead of C_t)
    jerk_psd_hold: float = 5.0
    hold_margin_m: float = 5e-3  # ... and the piston this far from either stop
    # Eqs. (5) (a hold) and (6) (a lift with the relief shut) with the piston's speed from the
    # dp/dt window's positions (their slope, at the window's centre with its dp/dt and mean
    # pressure) instead of the filter's speed
    speed_from_positions: bool = True
    q_payload: float = 10.0**2  # kg^2/s
    q_ln_ct: float = 0.1**2  # 1/s: a 10 s gap between holds re-opens it by about 30 %
    q_ln_cp: float = 0.01**2
    q_eta_m: float = field(default=0.001**2, metadata=NO_UNIT)  # 1/s (eta_m, not metres)
    # the flow meter's gain: prior 1 sigma of its class, and a slow random walk (a 1 %-class
    # turbine meter drifts a few tenths of a percent a year; 0.2 %/sqrt(h) is generous)
    flow_class: float = 0.01
    flow_gain_drift_per_sqrt_h: float = 0.002
    # while a low-pressure phase measures the gain, it may follow the meter quickly (a drift
    # is then flagged against the baseline, not absorbed silently); between lifts at pressure
    # it is taken as known instead (the reading goes to the pump; a fault is handed back)
    flow_gain_track_per_sqrt_s: float = 0.003
    sigma_delivery_rel: float = 0.004  # Eq. (6) model error (bore tolerance, valve leak), of Q_th
    relief_margin_pa: float = 5e5  # the relief counts as shut this far below cracking
    min_lift_speed_m_per_s: float = 0.02  # Eq. (6) only while the piston really moves
    low_p_pa: float = 20e5  # meter readings below this pump pressure see the gain alone
    low_p_s: float = 0.5  # ... in a run this long (a start-up transient is not one)
    separation_memory_s: float = 60.0  # a separating phase this recent still pins C_p
    # systematic (class) errors, 1 sigma, added to the reported sigmas
    class_p_pa: float = 0.3e5
    class_tq_rel: float = 0.005
    class_delivery_rel: float = 0.003
    class_eta_v: float = 0.001  # the leakage law and the thermometer (C_p(T) through Eq. 7)
    class_ln_ct: float = 0.1
    unknown_sigma: float = 0.03  # eta sigma above this: reported unknown (NaN / null)
    unknown_after_s: float = 30.0  # ... and so is an eta nothing has measured for this long
    gate: float = 25.0  # NIS threshold (5 sigma)
    gate_x: float = 400.0  # position: block means are robust already; transients are large
    gate_continuity: float = 100.0  # spikes are gone from block means; a leak's change is not one
    gate_reset_s: float = 0.3  # consecutive rejections this long mean the plant changed
    # ... and so, for the flow meter, do readings this long in a row beyond this many sigma on
    # one side (a meter stepped by less than the gate, its gain held during a lift)
    meter_run_sigma: float = 2.0
    settle_s: float = 0.3  # after a valve change, before continuity is trusted
    closed_cmd: float = 0.005  # |valve command| below this is closed
    stop_margin_m: float = 1.5e-3
    sigma_v_stop_m_per_s: float = 0.02e-3
    stop_force_margin: float = 0.15  # the cap force must exceed (or fall short of) the weight by this
    min_p_torque_pa: float = 20e5  # below this the torque says little about eta_m
    dpdt_window_s: float = 0.2  # the regression window for dp_A/dt
    # at low rates (long blocks) the windows above still span this many blocks at least
    min_window_blocks: int = 4
    max_log_step: float = 0.7  # largest change of ln C per update
    # the lowering as a witness of the cylinder (_valve_witness, and so is a lift against the
    # open relief: lift_witness): the valve's conductance per command
    # (commands in steps of lowering_cmd_step), learned in the opening period from at least
    # lowering_min_blocks blocks; an excess counts past lowering_sigmas of its scatter (at least
    # lowering_rel_floor of it) and past lowering_leak_factor times the leak flow already known
    lowering_witness: bool = True
    lift_witness: bool = True  # the same test of a lift against the open relief
    lowering_cmd_step: float = 0.05
    lowering_min_blocks: int = 20
    lowering_sigmas: float = 4.0
    lowering_rel_floor: float = 0.01
    lowering_leak_factor: float = 2.0
    lowering_min_dp_pa: float = 10e5
    leak_floor_after_s: float | None = 30.0  # then C_p, C_t learned become floors (None: off)
    init_sigma_payload_kg: float = 200.0
    # on an end stop the load is not weighed (the stop takes it), and a load is picked up or put
    # down there: leaving a stop re-opens the payload's variance, so that the first blocks off
    # it weigh the load anew instead of taking a heavier load for an acceleration
    payload_reopen_off_stop: bool = True
    # "actuator": pump, valve and cylinder; "pump": a pump circuit without the cylinder (a test
    # rig): the cylinder states are frozen and only the pump's equations (3, 4) are used
    circuit: str = "actuator"

    @property
    def q_gain(self) -> float:
        """Random-walk intensity of the flow meter's gain, 1/s."""
        return self.flow_gain_drift_per_sqrt_h**2 / 3600.0


@dataclass(frozen=True)
class Estimate:
    """The twin's estimate at one block (SI), with one-sigma uncertainties."""

    t_s: float
    x_m: float
    v_m_per_s: float
    payload_kg: float
    payload_sigma_kg: float
    leak_coeff: float  # C_t at the current oil temperature
    leak_coeff_40c: float
    leak_log_sigma: float  # sigma of ln C_t (relative uncertainty)
    pump_leak_coeff_40c: float
    eta_v: float  # at the current pump pressure and temperature
    eta_v_sigma: float
    eta_m: float
    eta_m_sigma: float
    eta_o: float
    eta_o_sigma: float
    flow_gain: float
    p_pump_pa: float
    p_cyl_pa: float
    t_oil_c: float
    valve_cmd: float
    loaded: bool
    informative_hold: bool  # the continuity equation was applied this block
    rejected: tuple[str, ...] = ()
    x_sigma_m: float = math.nan
    flow_gain_sigma: float = math.nan
    leak_coeff_40c_sigma: float = math.nan
    # what separates the meter's gain from the pump's leakage now (SEPARATIONS); "none": only
    # the meter's class, eta_v is ambiguous with the gain
    flow_separation: str = "none"
    delivery_informative: bool = False  # Eq. (6) was applied this block
    t_separated_s: float = -math.inf  # last block the piston or a low-pressure reading pinned C_p
    # the part of eta_v_sigma that is "pump or meter" (C_p's move since the piston or an idle
    # last told them apart, or since the opening period on a circuit where nothing does); the
    # monitor judges the apparent departure without it
    eta_v_cause_sigma: float = 0.0


_ESTIMATE_FIELDS = tuple(f.name for f in fields(Estimate))


def _new_estimate(values: dict) -> Estimate:
    """The ``Estimate`` whose fields are ``values`` (every field, keyed in declaration order):
    a frozen dataclass's ``__init__`` sets each of the 30 through ``object.__setattr__`` (about
    5 us a block), and a call by keywords builds its dict twice; this takes the caller's dict as
    the instance's own. Equal, field by field and in order, to the constructed one
    (tests/test_estimator_parity.py)."""
    if len(values) != len(_ESTIMATE_FIELDS):
        raise TypeError(f"Estimate takes {len(_ESTIMATE_FIELDS)} fields, got {len(values)}")
    e = object.__new__(Estimate)
    object.__setattr__(e, "__dict__", values)  # the caller's literal, in declaration order (test)
    return e


class Estimator:
    """One actuator's filter. ``step(block)`` returns an ``Estimate`` (or None before the first
    block with a position reading). ``kernels`` names the covariance algebra's implementation
    (``ekf_kernels.KERNELS``: predict, the scalar update's gain and Joseph forms, the sanitising):
    ``numpy``, the reference, or ``numba``, the same compiled; this class keeps the decisions
    (gates, runs, re-opening, separations) and calls them."""

    def __init__(self, params: Params, config: EstimatorConfig | None = None,
                 sample_period_s: float = 1e-3, block_samples: int = 20,
                 kernels: str = "auto") -> None:
        self.p = params
        self.cfg = config or EstimatorConfig()
        c = self.cfg
        # the covariance algebra (ekf_kernels: numpy, or the same compiled)
        self._k = ekf_kernels.load(kernels)
        self.kernels = ekf_kernels.name_of(self._k)
        # the windows are durations: in blocks at this rate (20 ms blocks: 10, 15, 25 blocks)
        block_s = sample_period_s * block_samples
        self.sample_period_s = sample_period_s
        self.dpdt_n = _blocks_in(c.dpdt_window_s, block_s, c.min_window_blocks)
        self.gate_reset = _blocks_in(c.gate_reset_s, block_s, c.min_window_blocks)
        self.low_p_n = _blocks_in(c.low_p_s, block_s, c.min_window_blocks)
        self.x = np.zeros(8)
        self.P = np.eye(8)
        self.started = False
        self.t_last = math.nan
        self._reject_run = dict.fromkeys(MEAS, 0)
        self._meter_run = 0  # the meter's readings in a row beyond meter_run_sigma, signed by side
        self.rejects = dict.fromkeys(MEAS, 0)
        self._valve_prev = 0.0
        self._t_valve_change = -math.inf
        # the last blocks' (times, pressures) for dp/dt: cap and pump line; and the positions'
        # (for a ringing hold). Each is (times, values, count): ekf_numpy's windows
        self._p_hist = _window(self.dpdt_n)
        self._ps_hist = _window(self.dpdt_n)
        self._x_hist = _window(self.dpdt_n)
        self._t_piston = -math.inf  # last block Eq. (6) was applied
        self._t_low_p = -math.inf  # last block the meter was read at low pump pressure
        self._t_cp_info = -math.inf  # last block the meter or the piston informed C_p
        self._low_run = 0  # consecutive accepted low-pressure meter readings
        self._t_em_info = -math.inf  # last block the torque informed eta_m
        self._y_meter = math.nan  # this block's meter innovation (z - h), m3/s
        self._lifting = False  # Eq. (6) applied to the last block (lifting, relief shut)
        self._at_stop_prev = False
        self._t_contact = -math.inf  # last block the piston reached or left an end stop
        self._lift_start = (math.nan, math.nan, math.nan)  # ln C_p, g, var ln C_p at its start
        self._lift_last = (math.nan, math.nan, math.nan, math.nan)  # Q_th, p_s, p_A, mu ratio
        self._x_lo = X_LO.copy()  # with the leakage floors once the baseline is learned
        self._lcp_open = math.nan  # ln C_p40 at the end of the opening period
        self._lcp_sep = math.nan  # ... as of the last block whose piston or idle pinned the gain
        self._vcp_sep = math.nan  # ... and its variance then
        self._t_first = math.nan
        self._delivery_run: list[tuple[float, float, float]] = []  # rejected Eq. (6) blocks
        self._valve_k: dict[float, list[float]] = {}  # the valve's conductance per signed command, learning
        self._valve_ref: dict[float, tuple[float, float]] = {}  # ... learned: (median, scatter)
        self._lower_run: list[float] = []  # consecutive lowering blocks' excess C_t, m3/(s Pa)
        self._lift_run: list[float] = []  # ... and lift blocks' (against the open relief)
        self._x_run = 0  # consecutive blocks whose position reading was taken
        # while the meter's gain is taken as known (nothing separates it from C_p): the actual
        # error covariance of the estimate, which keeps the gain's uncertainty (None otherwise)
        self._Ph: np.ndarray | None = None
        self._F = np.eye(8)  # F and Q of the last predict
        self._q = np.zeros((8, 8))
        # (dt, F, F', Q) of the last predict in each regime (moving, held)
        self._pred = dict.fromkeys((False, True), (math.nan, None, None, None))
        # the last finite reading of each input, as Python floats (held over dropouts): numpy's
        # scalars would carry into every product of the step at several times a float's cost
        self._last_good = [math.nan] * len(CH)
        self._sigma_block = self.cfg.sigma_p_pa / math.sqrt(block_samples)  # a block mean's noise
        self._sigma_x_block = self.cfg.sigma_x_m / math.sqrt(block_samples)  # ... a position's
        self._cap_rings = False  # the cap pressure's dp/dt window rings, as of the last block
        cyl, pump = params.cylinder, params.pump
        self.area = cyl.area_m2
        self.d_per_rad = pump.displacement_m3_per_rev / (2.0 * math.pi)

    # -- helpers -------------------------------------------------------------------------
    def _mu_ratio(self, t_c: float) -> float:
        """mu(40 C) / mu(T) from Eq. (7): leakage at T is C_40 times this."""
        fl = self.p.fluid
        return math.exp(fl.alpha_per_c * (t_c - fl.viscosity_ref_temp_c))

    def _init(self, b: Block) -> None:
        cyl, pump = self.p.cylinder, self.p.pump
        x0 = b.mean[CH["x_m"]]
        x0 = x0 if math.isfinite(x0) else 0.0
        self.x[:] = [x0, 0.0, 0.0, self.p.load.mass_kg, math.log(cyl.leak_coeff_m3_per_s_pa),
                     math.log(pump.leak_coeff_m3_per_s_pa), self.p.efficiency.eta_m0, 1.0]
        self.P = np.diag([1e-6, 1e-2, 1.0, self.cfg.init_sigma_payload_kg**2, 1.5**2, 0.7**2,
                          0.05**2, self.cfg.flow_class**2])
        self._Ph = None
        if not math.isfinite(self._t_first):
            self._t_first = b.t_mid_s
        self.started = True
        self.t_last = b.t_mid_s

    def _predict(self, dt: float, held: bool = False) -> None:
        """x = F x, P = F P F' + Q over ``dt``. ``held``: the valve has been closed and settled,
        the piston hangs on its trapped oil off the stops, so its acceleration barely changes:
        the white-jerk intensity is ``jerk_psd_hold`` instead of ``jerk_psd``."""
        c = self.cfg
        # blocks come at a fixed period: F and Q are cached per regime. Within 1 us of it (the
        # recordings' time grid; block times near 1.8e9 s carry ~0.2 us of float rounding) is
        # the same period
        cached = self._pred[held]
        if abs(dt - cached[0]) < 1e-6:
            _, F, FT, q = cached
        else:
            F = np.eye(8)
            F[IX, IV] = dt
            F[IX, IA] = 0.5 * dt * dt
            F[IV, IA] = dt
            q = np.zeros((8, 8))
            j = c.jerk_psd_hold if held else c.jerk_psd
            if c.circuit == "actuator":
                # = filterpy.common.Q_continuous_white_noise(3, dt, j) (tests/test_estimator_q.py),
                # written out: importing filterpy.common costs seconds (filterpy.kalman, scipy)
                q[:3, :3] = j * np.array([[dt**5 / 20, dt**4 / 8, dt**3 / 6],
                                          [dt**4 / 8, dt**3 / 3, dt**2 / 2],
                                          [dt**3 / 6, dt**2 / 2, dt]])
                q[IM, IM] = c.q_payload * dt
                q[ICT, ICT] = c.q_ln_ct * dt
            q[ICP, ICP] = c.q_ln_cp * dt
            q[IEM, IEM] = c.q_eta_m * dt
            q[IG, IG] = c.q_gain * dt
            FT = F.T
            self._pred[held] = (dt, F, FT, q)
        self._F, self._q = F, q
        self.x, self.P, self._Ph = self._k.predict(self.x, self.P, self._Ph, F, FT, q)

    def _honest(self) -> np.ndarray:
        """The estimate's actual error covariance: ``_Ph`` while the meter's gain is taken as
        known, else ``P``."""
        return self.P if self._Ph is None else self._Ph

    def _separate(self) -> None:
        """Something separates the meter's gain from C_p again: the estimate's actual
        covariance (with the gain's uncertainty and its correlation with C_p) becomes the
        filter's."""
        if self._Ph is not None:
            self.P, self._Ph = self._Ph, None

    def _update(self, name: str, y: float, H: np.ndarray | int, R: float,
                informs: tuple[int, ...], gate: float | None = None, one_sided: bool = False,
                consider: int | None = None, release: bool = False) -> bool:
        """Scalar update with innovation ``y`` (z - h(x)); returns True if applied. ``H``: the
        Jacobian row dh/dx, or the index j of the one state a reading measures directly
        (H = e_j: then PH' is P's column j and HPH' its element jj, the same numbers without
        the products by zero). ``consider``: a state the reading depends on but may not learn (the
        meter's gain where nothing separates it from C_p): the estimate and ``P`` take it as
        known (its column of H zeroed, its gain zero, its value and variance kept), while
        ``_Ph``, the estimate's actual error covariance, propagates with the reading's full H
        and so keeps the state's uncertainty. The gate judges an innovation by its actual
        variance."""
        if not (math.isfinite(y) and math.isfinite(R)):
            return False
        if isinstance(H, int):
            j, H = H, _NO_ROW
        else:
            j = -1
        cons = -1 if consider is None else consider
        if consider is not None and self._Ph is None:
            self._Ph = self.P.copy()
        k = self._k
        cfg = self.cfg
        limit = cfg.gate if gate is None else gate
        # the common case in one call: applied unless gated or, one-sided, far (either judged
        # below; a reading applied here is not far, so it ends the meter's run)
        far_limit = cfg.meter_run_sigma ** 2 if one_sided else math.inf
        applied, S, nis, self.x, self.P, self._Ph = k.update(
            self.x, self.P, self._Ph, H, j, cons, y, R, cfg.max_log_step, limit, far_limit,
            one_sided and release)
        if applied:
            if one_sided:
                self._meter_run = 0
            self._reject_run[name] = 0
            return True
        pre = None
        if not S > 0:
            return False
        if nis > limit:
            self._reject_run[name] += 1
            self.rejects[name] += 1
            persists = self._reject_run[name] >= self.gate_reset
            if not persists:
                return False
        else:
            # one-sided and far (a reading below the gate and not far was applied by ``update``
            # above): a disagreement below the gate that stays on one side, reading after reading, is
            # as persistent as one beyond it (by chance: 2.3 % a reading, to the power of the run)
            run, side = self._meter_run, (1 if y > 0 else -1)
            # (with ``release``: judged by the estimate's own covariance, the consider state
            # taken as known: is the change one its partner's random walk explains?)
            far = (y * y / S if release else nis) > cfg.meter_run_sigma ** 2
            run = (run + side if run * side >= 0 else side) if far else 0
            persists = abs(run) >= self.gate_reset
            self._meter_run = 0 if persists else run
        if persists and consider is not None and release:
            # a change faster than the consider state's partner follows: its own (a meter step
            # between lifts), learned from here with the actual covariance
            self._separate()
            cons = -1
        if persists:
            # persistent disagreement: the plant changed; re-open the states this informs
            for i in informs:
                self._widen(i)
            pre = None  # P changed: S and P H' anew
        self._reject_run[name] = 0
        self.x, self.P, self._Ph = k.apply(self.x, self.P, self._Ph, H, j, cons, y, R,
                                           cfg.max_log_step, S, pre)
        return True

    def _clamp(self) -> None:
        np.maximum(self.x, self._x_lo, out=self.x)  # NaN stays NaN: _sanitise restarts on it
        np.minimum(self.x, X_HI, out=self.x)

    def _sanitise(self) -> None:
        """x clamped to its range; a state or covariance that is not finite restarts the
        filter on the next block with a position; variances <= 0 set to 1e-12."""
        ok, self.P, self._Ph = self._k.sanitise(self.x, self.P, self._Ph, self._x_lo, X_HI)
        if not ok:
            self.started = False  # re-initialise on the next block with a position

    def _block_windows(self, t: float, p_cap: float, p_pump: float, t_x: float, x: float
                       ) -> tuple[float, float, float, bool, float, float, bool, float, float]:
        """The block's three windows of the last ``dpdt_n`` blocks, pushed and fitted in one
        kernel call (``block_windows``): the cap pressure's slope dp_A/dt (least squares), its
        1-sigma noise, the window's mean pressure, and whether the window rings; the pump line's
        slope and noise; whether the positions' window (at ``t_x``, the positions' mean time) is
        full, and its slope (the piston's speed from kinematics alone) and noise. Each slope
        belongs to its window's centre, and so does the mean, which keeps a fast exponential
        decay (a big leak against a stop) unbiased. A window rings when its scatter about the
        line is beyond ``RINGING_VAR_RATIO`` times its noise variance (a piston ringing on its
        oil column, a transient: the window is then no line, and its slope no measurement). A
        block without the reading (a dropout, a reading flagged by its sender) empties that
        window: a slope is of the last blocks in a row, never of readings from before a gap
        taken as this block's (a window kept over a dropout holds its old slope, and every
        block of the dropout then used it again as new evidence). NaN where a window is not
        full."""
        return self._k.block_windows(self._p_hist, self._ps_hist, self._x_hist, t, p_cap, p_pump,
                                     t_x, x, self._sigma_block, self._sigma_x_block,
                                     RINGING_VAR_RATIO)

    # -- the step --------------------------------------------------------------------------
    def step(self, b: Block) -> Estimate | None:
        c, cyl, fl = self.cfg, self.p.cylinder, self.p.fluid
        # scalars from here on: Python floats are cheaper than numpy's. A reading outside
        # PLAUSIBLE_LO..HI is missing (NaN compares False: it stays NaN)
        m = [math.nan if v < lo or v > hi else v for v, (lo, hi) in zip(b.mean.tolist(), PLAUSIBLE)]
        cnt = [k or 1 for k in b.count.tolist()]  # at least 1 (counts are >= 0; Python ints: exact)
        pump_only = c.circuit == "pump"
        if not self.started:
            if not pump_only and not math.isfinite(m[C_X]):
                return None
            self._init(b)
        dt = b.t_mid_s - self.t_last
        if not math.isfinite(dt) or dt <= 0:
            dt = self.sample_period_s * b.expected
        dt = min(dt, 5.0)
        self.t_last = b.t_mid_s
        # inputs, held over dropouts
        last_good = self._last_good
        for i in (C_TOIL, C_N, C_PPUMP, C_VALVE):
            if math.isfinite(m[i]):
                last_good[i] = m[i]
        t_oil = last_good[C_TOIL]
        n_rad = last_good[C_N]
        p_s = m[C_PPUMP]
        valve = last_good[C_VALVE]
        valve = 0.0 if not math.isfinite(valve) else valve
        if abs(valve - self._valve_prev) > c.closed_cmd:
            self._t_valve_change = b.t_s
        self._valve_prev = valve
        closed = abs(valve) < c.closed_cmd and (b.t_s - self._t_valve_change) > c.settle_s
        # held: the valve closed and settled, the piston hanging on its trapped oil away from
        # the stops (near one it may meet it, and its speed then drops to zero within a block)
        x_seen = m[C_X] if math.isfinite(m[C_X]) else self.x.item(IX)
        # and not ringing: a heavy load on a long oil column, lightly damped, oscillates for
        # seconds after the valve closes, and a tight model would take the swing for payload
        # and creep (as of the last block's dp/dt window: the prediction comes before it)
        held = (closed and not pump_only and not self._cap_rings
                and c.hold_margin_m < x_seen < cyl.stroke_m - c.hold_margin_m)
        self._predict(dt, held)
        # at low pressure the meter's gain may follow the meter (a drift is its own, and is
        # flagged against the baseline); between lifts at pressure it is taken as known until
        # the next lift (a consider state: the reading goes to the pump, _fast_move hands a
        # meter's fault back); during a lift it stays put, so that the meter pins the pump's
        # delivery and what the piston misses goes to the pump or the cylinder
        sep_now = self.separation(b.t_s)
        low = p_s < c.low_p_pa
        between = sep_now != "none" and not self._lifting and not low
        if (sep_now != "none" and not between) or low:
            self._separate()  # the gain is learned again from here: with the actual covariance
        if between:
            if self._Ph is None:
                self._Ph = self.P.copy()
        elif sep_now != "none" and not self._lifting:
            self.P[IG, IG] += c.flow_gain_track_per_sqrt_s**2 * dt

        r_mu = self._mu_ratio(t_oil) if math.isfinite(t_oil) else 1.0
        rejected: list[str] = []
        x = self.x.tolist()  # after the predict, as Python floats
        stroke = cyl.stroke_m
        z = m[C_X] if not pump_only else math.nan
        x_seen_now = math.isfinite(z)
        x_now = z if x_seen_now else x[IX]
        # pinned on an end stop: near it, with the cap force pressing it there (so a piston
        # that starts to creep off the top stop as its trapped pressure decays is not pinned)
        p_cap = m[C_PCYL]
        weight = x[IM] * self.p.load.gravity_m_per_s2
        if math.isfinite(p_cap):
            up = p_cap * self.area
            at_top = x_now > stroke - c.stop_margin_m and up > weight * (1 + c.stop_force_margin)
            at_bottom = x_now < c.stop_margin_m and up < weight * (1 - c.stop_force_margin)
        else:
            at_top = x_now > stroke - c.stop_margin_m
            at_bottom = x_now < c.stop_margin_m
        at_stop = at_top or at_bottom
        if at_stop != self._at_stop_prev:
            self._t_contact = b.t_s  # the piston reached or left a stop: a new regime
            if self._at_stop_prev and c.payload_reopen_off_stop:
                self._widen(IM)
        self._at_stop_prev = at_stop
        # without a position reading the piston is where the prediction says, within its
        # sigma: near a stop if that reaches it. (A dropout as the piston came down onto the
        # bottom stop left the prediction 4 mm above it, sigma 5 mm, and the stop's taking the
        # load read through Eq. (3) as a payload of 0 kg +-12 for the dropout's second.)
        reach = 0.0 if x_seen_now or pump_only else 3.0 * math.sqrt(self.P.item(IX, IX))
        near_stop = (x_now - reach < c.stop_margin_m
                     or x_now + reach > stroke - c.stop_margin_m)

        # 0. on an end stop the piston stands still (the stop's compliance is microns), and
        # without a position reading the stop gives its position: the speed pinned to zero alone
        # would move the unmeasured position along its correlation with the speed (an
        # innovation of the whole lowering speed put the piston 18 mm above the stop it sat on)
        if at_stop and not pump_only:
            if not x_seen_now:
                self._update("stop", (stroke if at_top else 0.0) - self.x.item(IX), IX,
                             c.stop_margin_m**2, (), math.inf)
            self._update("stop", 0.0 - self.x.item(IV), IV, c.sigma_v_stop_m_per_s**2, (), math.inf)
            self._update("stop", 0.0 - self.x.item(IA), IA, 1e-2, (), math.inf)

        # 1. position, at the mean time of the block's position readings: d after the block's
        # mid-time where lost frames took some of them (h = x + v d + a d^2 / 2, Blocks'
        # t_offset_s); taken as the mid-time's, a piston at 270 mm/s lost three readings at one
        # end of a block and was 0.4 mm (30 sigma) off, and the filter's speed swung +-40 mm/s
        # block to block, with the cap pressure's damping term and the payload after it
        x_ok = x_seen_now
        d_x = 0.0 if b.t_offset_s is None or not x_ok else float(b.t_offset_s[C_X])
        if x_ok:
            if d_x == 0.0:
                y_x, H_x = z - self.x.item(IX), IX
            else:
                H_x = np.zeros(8)
                H_x[IX], H_x[IV], H_x[IA] = 1.0, d_x, 0.5 * d_x * d_x
                y_x = z - float(H_x.dot(self.x))
            if not self._update("x", y_x, H_x, c.sigma_x_m**2 / cnt[C_X],
                                (IX, IV, IA), c.gate_x):
                rejected.append("x")
                x_ok = False
        self._x_run = self._x_run + 1 if x_ok else 0  # blocks in a row with the position taken

        # 2. cap pressure through Eq. (3)
        z = m[C_PCYL] if not pump_only else math.nan
        if math.isfinite(z) and not near_stop:
            xs = self.x.tolist()  # the state after the updates so far, as Python floats
            h, H = h_cap_pressure(xs, self.area, self.p.load.gravity_m_per_s2,
                                  cyl.damping_n_s_per_m)
            R = c.sigma_p_pa**2 / cnt[C_PCYL] + c.sigma_p_model_pa**2
            if not self._update("p_cyl", z - h, H, R, (IM,)):
                rejected.append("p_cyl")

        # 3. pump flow: g_q (Q_th - C_p(T) p_s)
        z = m[C_Q]
        self._y_meter = math.nan
        if math.isfinite(z) and math.isfinite(n_rad) and math.isfinite(p_s):
            xs = self.x.tolist()
            h, H = h_pump_flow(xs, self.d_per_rad, n_rad, p_s, r_mu)
            cp = math.exp(xs[ICP]) * r_mu
            R = ((c.sigma_q_rel * abs(z)) ** 2 / cnt[C_Q]
                 + (xs[IG] * cp * c.sigma_p_pa) ** 2 / cnt[C_PPUMP]
                 + (xs[IG] * self.d_per_rad * c.sigma_n_rad_per_s) ** 2)
            # a persistent disagreement re-opens what the other evidence does not pin: the gain
            # at low pressure or while the piston pins C_p; C_p while only a recent
            # low-pressure reading pins the gain; both when nothing does
            mem = c.separation_memory_s
            if p_s < c.low_p_pa or b.t_s - self._t_piston < mem:
                opens: tuple[int, ...] = (IG,)
            elif b.t_s - self._t_low_p < mem:
                opens = (ICP,)
            else:
                opens = (ICP,)  # the gain stays what its class says: nothing can learn it
            # nothing separates gain and leakage (on this circuit, or between two lifts): the
            # meter may not learn its own gain, so the whole reading goes to the pump's leakage,
            # the gain's uncertainty kept in the actual covariance _Ph (once the piston or a
            # low-pressure phase separates them, _Ph becomes P: the gain is learned, C_p moves
            # with it); between lifts a step of the meter releases the gain at once
            consider = IG if (sep_now == "none" or between) and not low else None
            # the meter's disagreement before its update: what a delivery reset weighs (below)
            self._y_meter = z - h
            if not self._update("q_pump", z - h, H, R, opens, one_sided=True,
                                consider=consider, release=between):
                rejected.append("q_pump")
            else:
                self._t_cp_info = b.t_s
                self._low_run = self._low_run + 1 if p_s < c.low_p_pa else 0
                if self._low_run >= self.low_p_n:
                    self._t_low_p = b.t_s
                    self._lcp_sep = float(self.x[ICP])
                    self._vcp_sep = float(self.P[ICP, ICP])
                if between and consider is not None:
                    self._fast_move(b.t_s, self.d_per_rad * n_rad, p_s, r_mu)

        # 4. shaft torque: D p_s / (2 pi eta_m)
        z = m[C_TQ]
        if math.isfinite(z) and math.isfinite(p_s) and p_s > c.min_p_torque_pa:
            xs = self.x.tolist()
            h, H = h_torque(xs, self.d_per_rad, p_s)
            R = (c.sigma_tq_nm**2 / cnt[C_TQ]
                 + (self.d_per_rad * c.sigma_p_pa / xs[IEM]) ** 2 / cnt[C_PPUMP])
            if not self._update("tq_shaft", z - h, H, R, (IEM,)):
                rejected.append("tq_shaft")
            else:
                self._t_em_info = b.t_s

        # 5. continuity while the valve is closed: Eqs. (1)+(2) with Q_A = 0
        p_now = m[C_PCYL] if not pump_only else math.nan
        # (the three windows of this block at once: the pump line's is stage 6's, the positions'
        # speed stages 5-7's; none depends on the updates between)
        dpdt, s_dpdt, p_a, rings, dps_dt, s_dps, x_full, v_x, s_v_x = self._block_windows(
            b.t_s, p_now, p_s if not pump_only else math.nan, b.t_s + d_x,
            m[C_X] if not pump_only else math.nan)
        self._cap_rings = rings
        informative = False
        window_s = self.dpdt_n * b.expected * self.sample_period_s
        # the dp_A/dt window must not straddle a change: the valve's, or the piston reaching a
        # stop as it creeps down (its speed drops to zero within a block)
        since = b.t_s - max(self._t_valve_change, self._t_contact)
        # A hold that rings (a piston swinging on its oil column) is taken over its window as a
        # whole: the trapped oil's content A_p x + V/beta p_A changes by the leak alone, the swing
        # trading displacement for compression, so the window's mean speed (its positions'
        # slope) goes with the window's dp/dt, not the filter's speed of this instant
        # (off the stops: near one, a window that is no line is the piston meeting the stop as
        # it creeps, the stop taking the load, and no swing)
        v_win = s_v_win = math.nan
        if (rings or c.speed_from_positions) and x_full and closed and not near_stop:
            v_win, s_v_win = v_x, s_v_x
        if (closed and since > c.settle_s + window_s
                and math.isfinite(p_a) and math.isfinite(dpdt) and p_a > 1e5
                and (not rings or (math.isfinite(v_win) and not near_stop))):
            xs = self.x.tolist()
            windowed = math.isfinite(v_win)
            if windowed:
                xs[IV] = v_win
            h, H = h_continuity(xs, self.area, cyl.dead_volume_m3, fl.bulk_modulus_pa, r_mu,
                                p_a, dpdt)
            ct = math.exp(xs[ICT]) * r_mu
            comp = (cyl.dead_volume_m3 + self.area * xs[IX]) / fl.bulk_modulus_pa
            R = (comp * s_dpdt) ** 2 + c.sigma_cont_m3_per_s**2 + (ct * c.sigma_p_pa) ** 2 / cnt[C_PCYL]
            if windowed:
                H[IV] = 0.0
                R += (self.area * s_v_win) ** 2
            informative = self._update("continuity", 0.0 - h, H, R, (ICT,), c.gate_continuity)
            if not informative:
                rejected.append("continuity")

        # 6. pump delivery while lifting with the relief shut: Eq. (6), the piston as flow meter
        delivered = False
        settled = (b.t_s - self._t_valve_change) > c.settle_s + window_s
        was_lifting = self._lifting
        self._lifting = (not pump_only and settled and valve > c.closed_cmd and not near_stop
                         and math.isfinite(p_s) and math.isfinite(n_rad) and math.isfinite(dpdt)
                         and math.isfinite(dps_dt) and math.isfinite(p_a)
                         and p_s < self.p.relief.crack_pa - c.relief_margin_pa
                         and self.x.item(IV) > c.min_lift_speed_m_per_s)
        if was_lifting and not self._lifting and self._opened(b.t_s):
            self._end_of_lift()
        if self._lifting:
            self._separate()  # the piston separates the gain from C_p (Eq. 6, below)
            q_th = self.d_per_rad * n_rad
            if not was_lifting:
                self._lift_start = (self.x[ICP], self.x[IG], self.P[ICP, ICP])
            self._lift_last = (q_th, p_s, p_a, r_mu)
            xs = self.x.tolist()
            v_lift = s_v_lift = math.nan
            if c.speed_from_positions and x_full:
                v_lift, s_v_lift = v_x, s_v_x
                xs[IV] = v_lift
            h, H = h_delivery(xs, self.area, cyl.dead_volume_m3, self.p.pump.line_volume_m3,
                              fl.bulk_modulus_pa, r_mu, q_th, p_s, p_a, dps_dt, dpdt)
            vol = cyl.dead_volume_m3 + self.area * xs[IX]
            cp = math.exp(xs[ICP]) * r_mu
            R = ((c.sigma_delivery_rel * q_th) ** 2 + (self.d_per_rad * c.sigma_n_rad_per_s) ** 2
                 + (vol / fl.bulk_modulus_pa * s_dpdt) ** 2
                 + (self.p.pump.line_volume_m3 / fl.bulk_modulus_pa * s_dps) ** 2
                 + (cp * c.sigma_p_pa) ** 2 / cnt[C_PPUMP])
            if math.isfinite(v_lift):
                H[IV] = 0.0
                R += (self.area * s_v_lift) ** 2
            # while the filter converges from its prior (the opening period), C_t is the holds'
            # alone: a start-up's gap is the pump's prior, not the seal
            if not self._opened(b.t_s):
                R += H[ICT] ** 2 * self.P[ICT, ICT]
                H[ICT] = 0.0
            # a persistent disagreement means the pump or the cylinder changed: the meter tells
            # which (_delivery_reset); a pump change re-opens the meter's gain too, so that the
            # meter is not what decides by how much
            delivered = self._opened(b.t_s) and self._delivery_reset(h, H, R, p_a * r_mu)
            if not delivered:
                delivered = self._update("delivery", 0.0 - h, H, R, (ICP, IG))
            if delivered:
                self._t_piston = self._t_cp_info = b.t_s
                self._lcp_sep = float(self.x[ICP])
                self._vcp_sep = float(self.P[ICP, ICP])
            else:
                rejected.append("delivery")

        # 7. the valve's orifice as a witness of the cylinder. Lowering: the cap's oil leaves
        # through it, and a leaking seal lets more out (the piston comes down faster than the
        # orifice passes). Lifting against the open relief, where Eq. (6) is blind (the relief's
        # flow is unmeasured): the orifice passes the pump line's oil into the cap, and a leaking
        # seal takes part of it past the piston (it rises on less than the orifice passes).
        # The piston's speed is the window's positions' slope: kinematics alone, at the window's
        # centre with its dp/dt and mean pressure. (The filter's speed also answers to the cap
        # pressure's force balance: after a payload change, until the payload state follows, it
        # was off by 14 % for a whole lift at a machine's 100 Hz, and a healthy lift read as a
        # leaking seal.)
        witness = (not pump_only and settled and not near_stop and math.isfinite(p_a)
                   and math.isfinite(dpdt) and self._x_run >= self.dpdt_n and math.isfinite(p_now)
                   and x_full)
        lowering = witness and c.lowering_witness and valve < -c.closed_cmd
        # (the relief open: never where Eq. 6 applies, which needs it shut)
        lift = (witness and c.lift_witness and valve > c.closed_cmd
                and math.isfinite(p_s) and p_s >= self.p.relief.crack_pa - c.relief_margin_pa)
        v_pos = v_x if lowering or lift else math.nan
        if lowering:
            p_t = m[C_PTANK]
            self._valve_witness(b.t_s, valve, p_a - (p_t if math.isfinite(p_t) else 0.0), p_a,
                                dpdt, v_pos, r_mu, self._lower_run, -1.0)
        else:
            self._lower_run.clear()
        if lift:
            self._valve_witness(b.t_s, valve, p_s - p_a, p_a, dpdt, v_pos, r_mu, self._lift_run, 1.0)
        else:
            self._lift_run.clear()

        self._learn_floors(b.t_s)
        self._sanitise()
        if not self.started:
            return None
        return self._estimate(b, t_oil, r_mu, p_s, n_rad, valve, informative, tuple(rejected),
                              delivered)

    def _valve_witness(self, t: float, valve: float, dp: float, p_a: float, dpdt: float,
                       v: float, r_mu: float, run: list[float], into: float) -> None:
        """The valve's orifice as a witness of the cylinder (Eqs. 1+2 with the orifice law): the
        flow through the valve, seen from the cap, ``into`` (A_p v + C_t(T) p_A + V(x)/beta
        dp_A/dt) over sqrt(dp), is the valve's conductance K at that command (``into`` -1: the
        lowering, the cap's oil out to tank, dp = p_A - p_T; +1: a lift against the open
        relief, the pump line's oil into the cap, dp = p_s - p_A). The opening period learns K
        per command (median and MAD of its blocks; a command's sign keeps the two paths
        apart); afterwards a flow the seal must have taken (a lowering that passes more than K
        says, a lift whose piston rises on less than K passes) for ``gate_reset_s`` in a row,
        by more than ``lowering_sigmas`` of K's scatter and more than ``lowering_leak_factor``
        times the leak flow C_t already explains, re-initialises C_t from it (its sigma
        re-opened: the next hold measures it). ``v``: the piston's speed from its positions
        (the window's slope, not the filter's). Only a seal's side counts (seals do not heal;
        the other side is the valve's). Departure from the paper: the paper uses neither the
        lowering nor the lift against the relief; the orifice law is the plant's usual
        turbulent one."""
        c, cyl = self.cfg, self.p.cylinder
        if not (dp > c.lowering_min_dp_pa and into * v > c.min_lift_speed_m_per_s):
            run.clear()
            return
        ct = math.exp(self.x[ICT]) * r_mu
        vol = cyl.dead_volume_m3 + self.area * float(self.x[IX])
        root = math.sqrt(dp)
        k = into * (self.area * v + ct * p_a + vol / self.p.fluid.bulk_modulus_pa * dpdt) / root
        u = round(valve / c.lowering_cmd_step) * c.lowering_cmd_step
        learned = self._valve_k.setdefault(u, [])
        if not self._opened(t):
            learned.append(k)
            return
        ref = self._valve_ref.get(u)
        if ref is None:
            if len(learned) < c.lowering_min_blocks:
                return
            med = float(np.median(learned))
            mad = float(np.median(np.abs(np.asarray(learned) - med)))
            ref = self._valve_ref[u] = (med, max(1.4826 * mad, c.lowering_rel_floor * abs(med)))
        k0, s_k = ref
        # beside K's scatter, what the two gauges' class errors make of K at this drop
        # (dK/K = dp / (2 dp_valve)): at a small drop a few tenths of a bar look like a valve
        # passing a few percent more (the sensor-fault scenario's tank gauge drifting 2 bar, at
        # a 16 bar lowering drop: K 4.5 % up, a false 7x leak with K's scatter alone)
        s_k = math.hypot(s_k, k0 * math.sqrt(2.0) * c.class_p_pa / (2.0 * dp))
        excess = -into * (k - k0) * root  # m3/s the valve's law and the C_t known do not explain
        if excess > max(c.lowering_sigmas * s_k * root, c.lowering_leak_factor * ct * p_a):
            run.append(excess / (p_a * r_mu))
            if len(run) >= self.gate_reset:
                self._reinit_ct(math.exp(self.x[ICT]) + sum(run) / len(run))
                run.clear()
        else:
            run.clear()

    def _fast_move(self, t: float, q_th: float, p_s: float, r_mu: float) -> None:
        """Between two separations the meter's change went to C_p (the gain taken as known).
        A move of ln C_p since the last separation beyond what its random walk allows (NIS of
        the move over its variance then plus ``q_ln_cp`` times the time since, past the gate)
        is no pump's: a pump wears over hours, a meter's fault (a step, a ramp over seconds)
        moves it far faster. The move is handed to the gain: C_p back to its separated value,
        the gain set to keep the meter's predicted reading, its variance re-opened and
        uncorrelated, so the next lift's piston learns it. Not in the paper: a single-cause
        test like ``_end_of_lift``."""
        c = self.cfg
        lcp0, var0 = self._lcp_sep, self._vcp_sep
        t_sep = max(self._t_piston, self._t_low_p)
        if not (math.isfinite(lcp0) and math.isfinite(var0) and q_th > 0 and math.isfinite(t_sep)):
            return
        d = float(self.x[ICP]) - lcp0
        var_walk = var0 + c.q_ln_cp * (t - t_sep)  # C_p's variance had only the pump moved it
        if not d * d > c.gate * var_walk:
            return
        cp0, cp1 = math.exp(lcp0) * r_mu, math.exp(self.x[ICP]) * r_mu
        q0, q1 = q_th - cp0 * p_s, q_th - cp1 * p_s
        if not (q0 > 0 and q1 > 0):
            return
        self.x[IG] = min(max(self.x[IG] * q1 / q0, X_LO[IG]), X_HI[IG])
        self.x[ICP] = lcp0
        self._reset_state(IG)  # the meter changed: the next lift's piston learns its gain
        # C_p is its separated value again, and as uncertain as then (with its walk since): the
        # variance it took from the meter's readings since is the meter's, handed over with the
        # move (left in C_p, it widened the next separation's variance, and so this gate, until
        # a second fault went by unseen)
        self._reset_state(ICP, var_walk)

    def _opened(self, t: float) -> bool:
        """Past the opening period (``leak_floor_after_s``): the filter has left its prior."""
        c = self.cfg
        return c.leak_floor_after_s is not None and t - self._t_first >= c.leak_floor_after_s

    def _end_of_lift(self) -> None:
        """A lift's verdict on what it changed: if the filter moved C_p and the meter's gain
        together, so that the meter's predicted reading stayed where it was, the meter did not
        see the flow the piston missed: the pump did not lose it, the cylinder did. Then C_p and
        the gain go back to what they were at the lift's start and the flow goes to C_t (with a
        re-opened variance the holds narrow). A pump that wore shows on the meter too and is
        left as it is. (The EKF alone splits such a gap by prior variances, which favour the
        pump and the gain together over a small seal leak's log coefficient.)"""
        lcp0, g0, var0 = self._lift_start
        q_th, p_s, p_a, r_mu = self._lift_last
        if not (math.isfinite(lcp0) and math.isfinite(q_th) and q_th > 0 and p_a > 0):
            return
        cp0, cp1 = math.exp(lcp0) * r_mu, math.exp(self.x[ICP]) * r_mu
        g1 = self.x[IG]
        lost = (cp1 - cp0) * p_s  # pump flow the lift put down to leakage, m3/s
        if not lost > 3.0 * cp0 * p_s * math.sqrt(var0):
            return
        seen = g1 * (q_th - cp1 * p_s) - g0 * (q_th - cp0 * p_s)  # the meter's predicted change
        if not _meter_says_cylinder(seen, g0 * lost):
            return
        self.x[ICP], self.x[IG] = lcp0, g0
        self._lcp_sep = lcp0  # what the lift's Eq. (6) separated is undone with it
        self._reinit_ct(math.exp(self.x[ICT]) + lost / (p_a * r_mu))

    def _reinit_ct(self, ct_new: float) -> None:
        """The cylinder changed: ln C_t40 from the flow it now loses, uncorrelated, with the
        re-opened variance ``RESET_VAR`` the holds narrow."""
        self.x[ICT] = min(math.log(ct_new), X_HI[ICT])
        self._reset_state(ICT)

    def _widen(self, i: int) -> None:
        """State i may have changed unseen: its variance at least ``RESET_VAR`` (as a
        persistent disagreement re-opens it), in P and in the actual covariance _Ph."""
        for P in (self.P,) if self._Ph is None else (self.P, self._Ph):
            P[i, i] = max(P[i, i], RESET_VAR[i])

    def _reset_state(self, i: int, var: float | None = None) -> None:
        """State i changed by a single-cause test: uncorrelated, its variance ``var`` (default
        ``RESET_VAR``), in P and in the actual covariance _Ph."""
        for P in (self.P,) if self._Ph is None else (self.P, self._Ph):
            P[i, :] = 0.0
            P[:, i] = 0.0
            P[i, i] = RESET_VAR[i] if var is None else var

    def _learn_floors(self, t: float) -> None:
        """Once, ``leak_floor_after_s`` into the run: the leakage coefficients learned by then,
        less 3 sigma, become floors. Pumps and seals wear; they do not heal: a reading that
        says the pump now leaks less than it did is the flow meter's, not the pump's (without
        this, a meter reading high is first taken for a pump that improved, and the piston,
        now slower than that pump would push it, for a leaking seal)."""
        c = self.cfg
        if c.circuit != "actuator" or math.isfinite(self._lcp_open) or not self._opened(t):
            return
        P = self._honest()
        for i in (ICP, ICT):
            self._x_lo[i] = max(X_LO[i], self.x[i] - 3.0 * math.sqrt(P[i, i]))
        self._lcp_open = float(self.x[ICP])

    def _delivery_reset(self, h: float, H: np.ndarray, R: float, pa_mu: float) -> bool:
        """Eq. (6) disagreeing for ``gate_reset_s`` (in blocks) in a row: did the pump or the cylinder
        change? Both slow the piston by the same flow; only a pump change slows the meter too
        (its reading falls by g times the lost flow). The hypothesis nearer to what the meter saw
        over the run wins. A cylinder change re-initialises C_t from the mean gap (C_p as known)
        with a wide variance the holds and later lifts narrow; a pump change, or no meter to ask,
        is left to the ordinary reset of ``_update`` (C_p and the gain re-opened). Returns True
        if C_t was re-initialised."""
        run = self._delivery_run
        S = float(H.dot(self.P.dot(H))) + R
        if not h * h / S > self.cfg.gate:
            run.clear()
            return False
        run.append((h / pa_mu if pa_mu > 0 else math.nan, h, self._y_meter))
        if len(run) < self.gate_reset:
            return False
        seen = [(d, hh, ym) for d, hh, ym in run if math.isfinite(ym) and math.isfinite(d)]
        run.clear()
        if 2 * len(seen) < self.gate_reset:
            return False  # the meter was silent: nothing tells the two apart
        meter = sum(ym for _, _, ym in seen)
        g_lost = self.x[IG] * sum(hh for _, hh, _ in seen)
        ct_new = math.exp(self.x[ICT]) + sum(d for d, _, _ in seen) / len(seen)
        if not (_meter_says_cylinder(meter, g_lost) and ct_new > math.exp(X_LO[ICT])):
            return False
        self._reject_run["delivery"] = 0
        self._reinit_ct(ct_new)
        return True

    def separation(self, t: float) -> str:
        """What has told the meter's gain from the pump's leakage within ``separation_memory_s``."""
        mem = self.cfg.separation_memory_s
        piston = t - self._t_piston < mem
        low = t - self._t_low_p < mem
        return SEPARATIONS[0 if piston and not low else 1 if low and not piston else 2 if low else 3]

    def _estimate(self, b, t_oil, r_mu, p_s, n_rad, valve, informative, rejected,
                  delivered=False) -> Estimate:
        c = self.cfg
        x, d = self.x.tolist(), self._honest().diagonal().tolist()
        ct40 = math.exp(x[ICT])
        cp40 = math.exp(x[ICP])
        p_use = p_s if math.isfinite(p_s) else 0.0
        q_th = self.d_per_rad * n_rad if math.isfinite(n_rad) and n_rad > 0 else math.nan
        sep = self.separation(b.t_s)
        if math.isfinite(q_th):
            leak_frac = cp40 * r_mu * p_use / q_th
            eta_v = min(max(1.0 - leak_frac, 1e-6), 1.0)
            # the filter's sigma plus the class of what measured it (piston: bore and speed)
            floor = c.class_delivery_rel if sep in ("piston", "piston+low_pressure") else 0.0
            # (nothing separates: the meter's gain is in C_p's actual variance, _Ph's)
            s_ev = math.sqrt((leak_frac * math.sqrt(d[ICP])) ** 2 + floor**2 + c.class_eta_v**2)
            # the pump's leakage moved since something last told it from the meter's gain (the
            # piston, an idle; where nothing ever does, since the opening period): the gain may
            # as well have moved (a drift beyond its class is a fault, and one that ramps
            # between two idles goes partly to C_p), so the whole move is also eta_v's
            # uncertainty (the value is the pump's reading of it)
            ref = self._lcp_open if sep == "none" else self._lcp_sep
            cause = (abs(cp40 - math.exp(ref)) * r_mu * p_use / q_th
                     if math.isfinite(ref) else 0.0)
        else:
            eta_v, s_ev, cause = math.nan, math.nan, 0.0
        em = x[IEM]
        # a torque gauge's class error and the pump-pressure gauge's scale eta_m alike
        p_rel = c.class_p_pa / p_s if math.isfinite(p_s) and p_s > c.min_p_torque_pa else 0.0
        s_em = math.sqrt(d[IEM] + (em * c.class_tq_rel) ** 2 + (em * p_rel) ** 2)
        if not s_ev <= c.unknown_sigma or b.t_s - self._t_cp_info > c.unknown_after_s:
            eta_v = math.nan  # nothing has measured the pump's leakage for long: unknown
        s_ev = math.hypot(s_ev, cause)  # measured, but by a reading of two causes
        if not s_em <= c.unknown_sigma or b.t_s - self._t_em_info > c.unknown_after_s:
            em = math.nan
        eta_o = eta_v * em
        # d eta_o = eta_m d eta_v + eta_v d eta_m (independent to first order)
        s_eo = math.sqrt((em * s_ev) ** 2 + (eta_v * s_em) ** 2) if math.isfinite(eta_o) else math.nan
        # payload: the cap-pressure gauge's class error is a force error A_p dp
        s_m = math.hypot(math.sqrt(d[IM]), self.area * c.class_p_pa / self.p.load.gravity_m_per_s2)
        s_lnct = math.hypot(math.sqrt(d[ICT]), c.class_ln_ct)
        return _new_estimate({
            # (every number a Python float already: x and d from tolist(), the inputs from the
            # step's lists)
            "t_s": b.t_mid_s, "x_m": x[IX], "v_m_per_s": x[IV],
            "payload_kg": x[IM], "payload_sigma_kg": s_m, "leak_coeff": ct40 * r_mu,
            "leak_coeff_40c": ct40, "leak_log_sigma": s_lnct, "pump_leak_coeff_40c": cp40,
            "eta_v": eta_v, "eta_v_sigma": s_ev, "eta_m": em, "eta_m_sigma": s_em,
            "eta_o": eta_o, "eta_o_sigma": s_eo, "flow_gain": x[IG],
            "p_pump_pa": p_s, "p_cyl_pa": b.mean.item(C_PCYL), "t_oil_c": t_oil,
            "valve_cmd": valve, "loaded": math.isfinite(p_s) and p_s > 100e5,
            "informative_hold": informative, "rejected": rejected,
            "x_sigma_m": math.sqrt(d[IX]), "flow_gain_sigma": math.sqrt(d[IG]),
            "leak_coeff_40c_sigma": ct40 * s_lnct, "flow_separation": sep,
            "delivery_informative": delivered, "t_separated_s": max(self._t_piston, self._t_low_p),
            "eta_v_cause_sigma": cause})


@dataclass
class Baseline:
    """The healthy machine's leakage, learned over an opening period or loaded from a file."""

    leak_coeff_40c: float = math.nan
    flow_gain: float = math.nan  # the meter's gain at the end of the baseline (its reference)
    samples: list[float] = field(default_factory=list)
    learn_s: float = 30.0
    t_start: float = math.nan
    fixed: bool = False
    source: str = "holds"  # "holds": learned from them; "filter": too few in the opening period
    holds: int = 0  # blocks the continuity equation was applied in

    @property
    def ready(self) -> bool:
        return math.isfinite(self.leak_coeff_40c)

    def observe(self, est: Estimate) -> None:
        if not math.isfinite(self.t_start):
            self.t_start = est.t_s
        if not math.isfinite(self.flow_gain) and est.t_s - self.t_start >= self.learn_s:
            self.flow_gain = est.flow_gain  # also with a leakage baseline from a file
        if self.fixed or self.ready:
            return
        self.holds += est.informative_hold
        if est.informative_hold and est.leak_log_sigma < 0.5:
            self.samples.append(math.log(est.leak_coeff_40c))
        if est.t_s - self.t_start >= self.learn_s and len(self.samples) >= 10:
            # the later half: the filter has converged from its prior by then
            tail = self.samples[len(self.samples) // 2:]
            self.leak_coeff_40c = math.exp(float(np.median(tail)))
        elif est.t_s - self.t_start >= self.learn_s and self.holds > 0:
            # too few informative holds in the opening period (holds too short to settle): the
            # baseline is the filter's C_t now, the configured value with what the holds said.
            # Waiting for more would learn the baseline from whatever the machine is by then,
            # a failed seal included (a circuit without a cylinder has no holds: none then)
            self.leak_coeff_40c = est.leak_coeff_40c
            self.source = "filter"

    def as_dict(self) -> dict:
        return {"leak_coeff_40c_m3_per_s_pa": self.leak_coeff_40c}
