"""The virtual actuator: the plant every test and the bench drives (pure computation).

    plant = Plant(params, scenario)        # scenario: hydrotwin.twin.plant.scenario (built-ins: adapters.rig.scenario_files)
    tr = plant.step()                      # advance dt (1 ms) -> Truth (frozen, SI)
    arrays = plant.run(10.0)               # advance 10 s -> dict of numpy arrays (per step)
    arrays = simulate(params, scenario, duration_s)   # from t = 0, including t = 0

The equations are in ``hydrotwin.twin.plant.model`` (shared with the scipy reference); the integrator is
``hydrotwin.twin.plant.integrate`` (TR-BDF2 at 1 ms). Parameter overrides in the scenario are applied on top of
``params``. Every array of ``simulate``/``run`` and every ``Truth`` field is SI with its unit
in its name (``p_pump_pa``, ``q_relief_m3_per_s``, ``t_oil_c``); ``phase_code`` indexes
``hydrotwin.twin.plant.scenario.PHASE_KINDS``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from hydrotwin.twin.plant.integrate import GAMMA, NewtonFailure, make_stepper, run_steps
from hydrotwin.twin.params import Params
from hydrotwin.twin.plant.model import _Array, consts_from, model
from hydrotwin.twin.plant.scenario import PHASE_KINDS, Inputs, Scenario, Schedule

DT_S = 1e-3
_MAX_DEPTH = 7  # sub-steps down to dt / 128
_EPS_S = 1e-9
_STEP_BLOCK = 2000  # steps of inputs precomputed for step()


@dataclass(frozen=True)
class Truth:
    """The plant's true state and true parameters at one instant (SI; temperatures in C)."""

    t_s: float
    x_m: float
    v_m_per_s: float
    a_m_per_s2: float
    p_pump_pa: float  # pump line (gauge)
    p_cyl_pa: float  # cap chamber (gauge)
    p_tank_pa: float
    t_oil_c: float
    q_pump_m3_per_s: float  # the pump's whole delivery D n - C_p p_s (upstream of the relief)
    q_pump_theoretical_m3_per_s: float  # D n
    q_pump_leak_m3_per_s: float
    q_relief_m3_per_s: float
    q_unload_m3_per_s: float
    q_valve_in_m3_per_s: float  # pump line -> cap (incl. spool leakage)
    q_valve_out_m3_per_s: float  # cap -> tank
    q_cyl_leak_m3_per_s: float
    q_cav_m3_per_s: float  # cavitation make-up into both volumes
    valve_cmd: float  # spool command -1..1 (+ lift)
    spool_pos: float  # actual spool position -1..1 (first-order lag)
    unload_cmd: float
    unload_pos: float
    n_shaft_rad_per_s: float
    tq_shaft_nm: float  # D p_s / (2 pi eta_m)
    p_shaft_w: float
    leak_coeff_m3_per_s_pa: float  # cylinder C_t effective (seal wear and temperature)
    leak_coeff_40c_m3_per_s_pa: float  # cylinder C_t at 40 C (seal wear only)
    pump_leak_coeff_m3_per_s_pa: float  # pump C_p effective
    pump_leak_coeff_40c_m3_per_s_pa: float
    eta_v: float  # q_pump / (D n) at the present p_s
    eta_v_ref: float  # volumetric efficiency at the map's reference pressure (180 bar), present T
    eta_m: float  # Eq. (9), offset form (= the EfficiencyMap's)
    payload_kg: float  # moving mass
    cooler_factor: float  # cooler capacity 0..1 (fault), times the thermostat opening
    seal_factor: float
    pump_wear_factor: float
    f_stop_n: float  # end-stop force on the piston (+ from the bottom stop, - from the top)
    p_heat_w: float  # all losses heating the oil
    p_cooler_w: float
    loss_pump_friction_w: float
    loss_pump_leak_w: float
    loss_relief_w: float
    loss_unload_w: float
    loss_valve_w: float  # throttling in the directional valve
    loss_cyl_leak_w: float
    loss_damping_w: float
    loss_end_stop_w: float
    loss_cavitation_w: float
    phase: str
    phase_code: int
    phase_index: int
    cycle: int


TRUTH_FIELDS: tuple[str, ...] = tuple(f.name for f in fields(Truth))


def outputs(y: np.ndarray, t: np.ndarray, inp: Inputs, params: Params) -> dict[str, np.ndarray]:
    """Truth arrays (every ``Truth`` field but ``phase``) from states ``y`` (n, 7+) at ``t``."""
    c = consts_from(params)
    amb = np.full(t.shape, params.thermal.ambient_c)
    u = (inp.valve_cmd, inp.unload_cmd, inp.mass_kg, inp.seal_factor, inp.pump_wear_factor,
         inp.cooler_factor, amb)
    cols = tuple(y[:, i] for i in range(7))
    r = model(cols, u, c, _Array)
    ps, pa, x, v, temp, s, su = cols
    lo = r["losses"]
    q_cp = r["cp"] * ps
    return {
        "t_s": t, "x_m": x, "v_m_per_s": v, "a_m_per_s2": r["acc"], "p_pump_pa": ps,
        "p_cyl_pa": pa, "p_tank_pa": np.full(t.shape, c.p_tank), "t_oil_c": temp,
        "q_pump_m3_per_s": r["q_pump"], "q_pump_theoretical_m3_per_s": np.full(t.shape, c.q_th),
        "q_pump_leak_m3_per_s": q_cp, "q_relief_m3_per_s": r["q_relief"],
        "q_unload_m3_per_s": r["q_unload"], "q_valve_in_m3_per_s": r["q_in"] + r["q_vleak"],
        "q_valve_out_m3_per_s": r["q_out"], "q_cyl_leak_m3_per_s": r["q_cleak"],
        "q_cav_m3_per_s": r["q_cav_s"] + r["q_cav_a"],
        "valve_cmd": inp.valve_cmd, "spool_pos": s, "unload_cmd": inp.unload_cmd,
        "unload_pos": su, "n_shaft_rad_per_s": np.full(t.shape, c.omega),
        "tq_shaft_nm": c.displacement * ps / (2.0 * np.pi * r["eta_m"]),
        "p_shaft_w": r["p_shaft"],
        "leak_coeff_m3_per_s_pa": r["ct"], "leak_coeff_40c_m3_per_s_pa": c.ct40 * inp.seal_factor,
        "pump_leak_coeff_m3_per_s_pa": r["cp"],
        "pump_leak_coeff_40c_m3_per_s_pa": c.cp40 * inp.pump_wear_factor,
        "eta_v": r["q_pump"] / c.q_th,
        "eta_v_ref": 1.0 - r["cp"] * params.efficiency.ref_pa / c.q_th,
        "eta_m": r["eta_m"], "payload_kg": inp.mass_kg,
        "cooler_factor": inp.cooler_factor * r["thermo"], "seal_factor": inp.seal_factor,
        "pump_wear_factor": inp.pump_wear_factor, "f_stop_n": r["f_bot"] - r["f_top"],
        "p_heat_w": r["heat"], "p_cooler_w": r["p_cool"],
        **{f"loss_{k}_w": val for k, val in lo.items()},
        "phase_code": inp.phase_code.astype(np.int8), "phase_index": inp.phase_index.astype(np.int32),
        "cycle": inp.cycle_index.astype(np.int64),
    }


def phase_names(arrays: dict[str, np.ndarray]) -> np.ndarray:
    """Phase kind names of a ``simulate`` result (an object array; for CSV and printing)."""
    return np.array(PHASE_KINDS, dtype=object)[arrays["phase_code"]]


class Plant:
    """The simulated actuator under ``scenario``, advanced in fixed steps of ``dt_s``."""

    def __init__(self, params: Params | None, scenario: Scenario, dt_s: float = DT_S):
        self.scenario = scenario
        self.params = scenario.params(params or Params())
        self.dt_s = float(dt_s)
        self.schedule = Schedule(scenario, self.params.load.mass_kg)
        self._c = consts_from(self.params)
        self._step = make_stepper(self._c)
        self._k = 0
        self._k_sub = 0
        self._cache: dict | None = None
        self._y, self._f = self._initial_state()

    # -- state ------------------------------------------------------------------------------
    @property
    def t_s(self) -> float:
        return self._k * self.dt_s

    @property
    def step_index(self) -> int:
        return self._k

    def _inputs_rows(self, t: np.ndarray) -> tuple[Inputs, np.ndarray]:
        inp = self.schedule.inputs(t)
        rows = np.column_stack([inp.valve_cmd, inp.unload_cmd, inp.mass_kg, inp.seal_factor,
                                inp.pump_wear_factor, inp.cooler_factor,
                                np.full(t.shape, self.params.thermal.ambient_c)])
        return inp, rows

    def _initial_state(self):
        p, c = self.params, self._c
        inp, rows = self._inputs_rows(np.array([0.0]))
        mass = float(inp.mass_kg[0])
        x0 = float(self.scenario.initial_x_m)
        if x0 <= 0.0:
            pa0, x0 = c.p_tank, -max(mass * c.g - c.area * c.p_tank, 0.0) / c.k_stop
        else:
            pa0 = mass * c.g / c.area
        y = (c.p_tank, pa0, x0, 0.0, p.thermal.initial_c, float(rows[0, 0]), float(rows[0, 1]))
        r = model(y, tuple(rows[0].tolist()), c)
        dy = r["dy"]
        return y + (r["heat"],), (dy[0], dy[1], dy[3])

    def state(self) -> np.ndarray:
        """Present state vector (p_s, p_A, x, v, T, s, s_u) as a float array."""
        return np.array(self._y[:7])

    # -- stepping ---------------------------------------------------------------------------
    def _substep(self, k_abs: int, y, f, ia, ib):
        """Redo step ``k_abs`` in halves (recursively) until the error estimate is met; the
        inputs inside the step are interpolated linearly between its ends ``ia`` and ``ib``."""
        d = [b - a for a, b in zip(ia, ib)]
        y, f = self._refine(ia, d, 0.0, 0.5, y, f, 1)
        return self._refine(ia, d, 0.5, 0.5, y, f, 1)

    def _refine(self, ia, d, th0: float, dth: float, y, f, depth: int):
        h = dth * self.dt_s
        u0 = [a + th0 * b for a, b in zip(ia, d)]
        ug = [a + (th0 + GAMMA * dth) * b for a, b in zip(ia, d)]
        u1 = [a + (th0 + dth) * b for a, b in zip(ia, d)]
        try:
            y1, f1, err = self._step(y, f, h, u0, ug, u1)
        except (NewtonFailure, ZeroDivisionError, OverflowError):
            if depth >= _MAX_DEPTH:
                t = (self._k_sub + th0) * self.dt_s
                raise NewtonFailure(f"plant: no convergence at t = {t:.6f} s") from None
            err = np.inf
        if err <= 1.0 or depth >= _MAX_DEPTH:
            return y1, f1
        y, f = self._refine(ia, d, th0, dth / 2.0, y, f, depth + 1)
        return self._refine(ia, d, th0 + dth / 2.0, dth / 2.0, y, f, depth + 1)

    def _block(self, k0: int, n: int) -> dict:
        """Inputs of steps k0 .. k0+n-1 (start, stage, end rows) and the Inputs at t_k0..t_k0+n."""
        h = self.dt_s
        ks = np.arange(k0, k0 + n + 1)
        # a step sees its inputs' right limit at its start and left limit at its end, so an
        # input step on the grid (a phase change) is not smeared over the previous step
        grid, start = self._inputs_rows(h * ks)
        _, end = self._inputs_rows(h * ks[1:] - _EPS_S)
        _, stage = self._inputs_rows(h * (ks[:-1] + GAMMA))
        return {"k0": k0, "n": n, "grid": grid, "start": start, "stage": stage, "end": end,
                "rows": start.tolist()}

    def _advance(self, n: int, block: dict | None = None) -> np.ndarray:
        k0 = self._k
        if block is None:
            block = self._block(k0, n)
        i = k0 - block["k0"]
        out = np.empty((n, 8))

        def sub(k, y, f, ia, ib):
            self._k_sub = k0 + k
            return self._substep(k0 + k, y, f, ia, ib)

        self._y, self._f = run_steps(self._step, self._y, self._f, self.dt_s,
                                     block["start"][i:i + n], block["stage"][i:i + n],
                                     block["end"][i:i + n], out, sub)
        self._k += n
        return out

    def run(self, duration_s: float) -> dict[str, np.ndarray]:
        """Advance ``duration_s`` (rounded to whole steps); truth arrays of the new steps."""
        n = int(round(duration_s / self.dt_s))
        k0 = self._k
        chunks = []
        while n > 0:
            m = min(n, 20000)
            chunks.append(self._advance(m))
            n -= m
        y = np.concatenate(chunks) if chunks else np.empty((0, 8))
        t = self.dt_s * np.arange(k0 + 1, k0 + 1 + len(y))
        return outputs(y, t, self.schedule.inputs(t), self.params)

    def step(self) -> Truth:
        """Advance one step (dt_s) and return the truth at its end."""
        b = self._cache
        if b is None or not b["k0"] <= self._k < b["k0"] + b["n"]:
            b = self._cache = self._block(self._k, _STEP_BLOCK)
        self._advance(1, b)
        return self.truth()

    def truth(self) -> Truth:
        """The truth at the present instant."""
        b = self._cache
        if b is None or not b["k0"] <= self._k <= b["k0"] + b["n"]:
            b = self._cache = self._block(self._k, _STEP_BLOCK)
        i = self._k - b["k0"]
        g = b["grid"]
        return truth_from(self._y, self.t_s, b["rows"][i], int(g.phase_code[i]),
                          int(g.phase_index[i]), int(g.cycle_index[i]), self._c, self.params)


def truth_from(y, t_s: float, u, phase_code: int, phase_index: int, cycle: int, c, params) -> Truth:
    """A ``Truth`` from one state (floats) and its input row (scalar path of ``outputs``)."""
    r = model(tuple(y[:7]), tuple(u), c)
    ps, pa, x, v, temp, s, su = y[:7]
    lo = r["losses"]
    return Truth(
        t_s=t_s, x_m=x, v_m_per_s=v, a_m_per_s2=r["acc"], p_pump_pa=ps, p_cyl_pa=pa,
        p_tank_pa=c.p_tank, t_oil_c=temp, q_pump_m3_per_s=r["q_pump"],
        q_pump_theoretical_m3_per_s=c.q_th, q_pump_leak_m3_per_s=r["cp"] * ps,
        q_relief_m3_per_s=r["q_relief"], q_unload_m3_per_s=r["q_unload"],
        q_valve_in_m3_per_s=r["q_in"] + r["q_vleak"], q_valve_out_m3_per_s=r["q_out"],
        q_cyl_leak_m3_per_s=r["q_cleak"], q_cav_m3_per_s=r["q_cav_s"] + r["q_cav_a"],
        valve_cmd=u[0], spool_pos=s, unload_cmd=u[1], unload_pos=su,
        n_shaft_rad_per_s=c.omega, tq_shaft_nm=c.displacement * ps / (2.0 * math.pi * r["eta_m"]),
        p_shaft_w=r["p_shaft"], leak_coeff_m3_per_s_pa=r["ct"],
        leak_coeff_40c_m3_per_s_pa=c.ct40 * u[3], pump_leak_coeff_m3_per_s_pa=r["cp"],
        pump_leak_coeff_40c_m3_per_s_pa=c.cp40 * u[4], eta_v=r["q_pump"] / c.q_th,
        eta_v_ref=1.0 - r["cp"] * params.efficiency.ref_pa / c.q_th, eta_m=r["eta_m"],
        payload_kg=u[2], cooler_factor=u[5] * r["thermo"], seal_factor=u[3],
        pump_wear_factor=u[4], f_stop_n=r["f_bot"] - r["f_top"], p_heat_w=r["heat"],
        p_cooler_w=r["p_cool"], **{f"loss_{k}_w": val for k, val in lo.items()},
        phase=PHASE_KINDS[phase_code], phase_code=phase_code, phase_index=phase_index, cycle=cycle)


def simulate(params: Params | None = None, scenario: Scenario | None = None,
             duration_s: float | None = None, dt_s: float = DT_S) -> dict[str, np.ndarray]:
    """Truth arrays at every step from t = 0 to ``duration_s`` (default: the scenario's)."""
    plant = Plant(params, scenario, dt_s)
    dur = plant.scenario.duration_s if duration_s is None else duration_s
    t0 = np.array([0.0])
    first = outputs(np.array([plant._y]), t0, plant.schedule.inputs(t0), plant.params)
    rest = plant.run(dur)
    return {k: np.concatenate((first[k], rest[k])) for k in first}


__all__ = ["Plant", "Truth", "TRUTH_FIELDS", "simulate", "outputs", "phase_names", "DT_S"]
