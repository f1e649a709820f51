"""Reference B of the replay benchmark: the obvious first implementation of the twin.

Every frame of a candump ``.log`` is read with python-can's ``can.LogReader``, decoded with
cantools (``db.decode_message`` per frame, ``adapters/can/hydrotwin.dbc``), assembled into 1 kHz
samples, and each sample is fed to a plain filterpy ``UnscentedKalmanFilter`` (no blocks, no
vectorisation), with the circuit's physics as the process model:

    state  s = [x, v, p_A, m, ln C_t, eta_v, eta_m]  (x in mm, v in mm/s, p_A in bar inside the
           filter, so the sigma points are well conditioned)
    x' = v,  m v' = A p_A - m g - B v                                   Eq. (3)
    p_A' = beta / V(x) (Q_A - A v - C_t p_A)                            Eqs. (1)-(2)
    Q_A  = valve orifice flow from the pump (lifting) or to tank (lowering), 0 when closed
    m, ln C_t, eta_v, eta_m: random walks
    z = [x, p_cyl, q_pump = eta_v D n, tq = D p_s / (2 pi eta_m)] (drive channels at 100 Hz)

It is graded on the bench truth like the twin (``grade``), and ``fast_run`` gives the twin's
own estimates of the same file through the real replay path, for a side-by-side comparison.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np

from hydrotwin.twin.params import Params
from hydrotwin.twin.units import M3S_PER_LPM, PA_PER_BAR, RAD_S_PER_RPM, UNITS

DBC = Path(__file__).resolve().parents[1] / "adapters" / "can" / "hydrotwin.dbc"
# the DBC's edge units in SI (twin.units' factors)
BAR, LPM, MM, RPM = PA_PER_BAR, M3S_PER_LPM, UNITS["mm"][1], RAD_S_PER_RPM


def read_floor(path: Path, limit_s: float | None = None) -> int:
    """Reference A: iterate the file with ``can.LogReader`` alone; returns the frame count."""
    import can

    n = 0
    t_end = None
    for msg in can.LogReader(str(path)):
        if limit_s is not None:
            if t_end is None:
                t_end = msg.timestamp + limit_s
            elif msg.timestamp >= t_end:
                break
        n += 1
    return n


class NaiveTwin:
    """filterpy UKF at 1 kHz on the physics above."""

    def __init__(self, params: Params | None = None) -> None:
        from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

        p = params or Params()
        self.p = p
        cyl = p.cylinder
        self.A = math.pi * cyl.bore_m**2 / 4
        self.V0, self.stroke, self.B = cyl.dead_volume_m3, cyl.stroke_m, cyl.damping_n_s_per_m
        self.beta, self.rho, self.g = p.fluid.bulk_modulus_pa, p.fluid.density_kg_per_m3, p.load.gravity_m_per_s2
        self.kv = p.valve.discharge_coeff * p.valve.area_max_m2 * math.sqrt(2.0 / self.rho)
        self.d_rad = p.pump.displacement_m3_per_rev / (2 * math.pi)
        self.dt = 1e-3
        pts = MerweScaledSigmaPoints(7, alpha=0.5, beta=2.0, kappa=0.0)
        f = UnscentedKalmanFilter(dim_x=7, dim_z=2, dt=self.dt, fx=self.fx, hx=self.hx2, points=pts)
        f.x = np.array([0.0, 0.0, 0.0, p.load.mass_kg, math.log(cyl.leak_coeff_m3_per_s_pa),
                        p.efficiency.eta_v0, p.efficiency.eta_m0])
        f.P = np.diag([1.0, 10.0**2, 5.0**2, 200.0**2, 1.5**2, 0.05**2, 0.05**2])
        dt = self.dt
        # process noise per step: position/velocity (unmodelled end stops, spool lag), pressure
        # (unmodelled relief and spool dynamics), random walks of the slow states
        f.Q = np.diag([1e-4, 10.0**2 * dt, 20.0**2 * dt, 10.0**2 * dt, 0.1**2 * dt,
                       0.02**2 * dt, 0.001**2 * dt])
        self.R2 = np.diag([0.05**2, 0.625**2])
        self.R4 = np.diag([0.05**2, 0.625**2, (0.01 * 45 * LPM) ** 2, 0.2**2])
        self.f = f
        self.started = False

    def fx(self, s, dt, valve=0.0, p_s=0.0):
        x, v, pa, m, lnct, ev, em = s
        x, v, pa = x * MM, v * MM, pa * BAR
        m = max(m, 10.0)
        if valve > 0.005:
            dp = max(p_s - pa, 0.0)
            qa = self.kv * valve * math.sqrt(dp)
        elif valve < -0.005:
            qa = -self.kv * (-valve) * math.sqrt(max(pa, 0.0))
        else:
            qa = 0.0
        vol = self.V0 + self.A * min(max(x, 0.0), self.stroke)
        dpa = self.beta / vol * (qa - self.A * v - math.exp(lnct) * pa)
        acc = (self.A * pa - m * self.g - self.B * v) / m
        v2 = v + acc * dt
        x2 = x + v * dt
        if (x2 >= self.stroke and v2 > 0) or (x2 <= 0.0 and v2 < 0):  # end stops
            v2 = 0.0
            x2 = min(max(x2, 0.0), self.stroke)
        return np.array([x2 / MM, v2 / MM, (pa + dpa * dt) / BAR, s[3], lnct, ev, em])

    def hx2(self, s):
        return np.array([s[0], s[2]])

    def hx4(self, s, n=0.0, p_s=0.0):
        return np.array([s[0], s[2], s[5] * self.d_rad * n,
                         self.d_rad * p_s / max(s[6], 0.05)])

    def step(self, smp: dict) -> None:
        f = self.f
        if not self.started:
            f.x[0], f.x[2] = smp["x"] / MM, smp["p_cyl"] / BAR
            self.started = True
        f.predict(valve=smp["valve"], p_s=smp["p_pump"])
        if smp.get("n") is not None and smp["p_pump"] > 20e5:
            z = np.array([smp["x"] / MM, smp["p_cyl"] / BAR, smp["q"], smp["tq"]])
            f.update(z, R=self.R4, hx=self.hx4, n=smp["n"], p_s=smp["p_pump"])
        else:
            f.update(np.array([smp["x"] / MM, smp["p_cyl"] / BAR]), R=self.R2, hx=self.hx2)
        f.x[3] = min(max(f.x[3], 10.0), 1e5)
        f.x[5] = min(max(f.x[5], 0.05), 1.0)
        f.x[6] = min(max(f.x[6], 0.05), 1.0)


def naive_run(path: Path, duration_s: float, node: int = 1, every: int = 20) -> dict:
    """Read, decode and filter the first ``duration_s`` of ``path``; estimates every ``every``
    samples (so the grading sees the same 50 Hz as the twin's blocks)."""
    import can
    import cantools

    db = cantools.database.load_file(str(DBC))
    ids = {0x180 + node: "P", 0x280 + node: "M", 0x380 + node: "D"}
    tw = NaiveTwin()
    t0 = time.perf_counter()
    rows = []
    frames = samples = 0
    pending: dict = {}
    drive = None
    t_first = None
    for msg in can.LogReader(str(path)):
        if t_first is None:
            t_first = msg.timestamp
        if msg.timestamp - t_first >= duration_s:
            break
        frames += 1
        kind = ids.get(msg.arbitration_id)
        if kind is None:
            continue
        sig = db.decode_message(msg.arbitration_id, msg.data)
        if kind == "D":
            drive = sig
        elif kind == "P":
            pending = {"t": msg.timestamp, "p_pump": sig["p_pump"] * BAR, "p_cyl": sig["p_cyl"] * BAR}
        elif kind == "M" and pending:
            smp = dict(pending, x=sig["x_piston"] * MM, q=sig["q_pump"] * LPM,
                       valve=sig["valve_cmd"] / 100.0)
            if drive is not None:
                smp.update(n=drive["n_shaft"] * RPM, tq=drive["tq_shaft"], t_oil=drive["t_oil"])
                drive = None
            tw.step(smp)
            samples += 1
            pending = {}
            if samples % every == 0:
                s = tw.f.x
                rows.append((smp["t"] - t_first, s[5], s[6], s[3]))
    wall = time.perf_counter() - t0
    a = np.array(rows).reshape(-1, 4)
    return {"wall_s": wall, "frames": frames, "samples": samples, "sim_s": samples * 1e-3,
            "t": a[:, 0], "eta_v": a[:, 1], "eta_m": a[:, 2], "payload_kg": a[:, 3]}


def fast_run(path: Path) -> dict:
    """The twin's estimates of ``path`` through the replay path (ReplaySource -> Pipeline)."""
    from hydrotwin.adapters.runtime.pipeline import Pipeline
    from hydrotwin.adapters.runtime.replay_source import ReplaySource
    from hydrotwin.twin.actuator import Twin

    rows = []

    class Collect:
        def handle(self, outs):
            for o in outs:
                e = o.estimate
                if e is not None:
                    rows.append((e.t_s, e.eta_v, e.eta_m, e.payload_kg))

        def close(self):
            pass

    t0 = time.perf_counter()
    twin = Twin(Params())
    pipe = Pipeline(twin, [Collect()])
    src = ReplaySource(path)
    t_first = None
    for _, cols in src:
        pipe.push(cols)
    pipe.finish()
    wall = time.perf_counter() - t0
    a = np.array(rows, dtype=float).reshape(-1, 4)
    t_first = a[0, 0] if len(a) else 0.0
    # block times are absolute (recording timestamps); the truth is from the run's start
    from benchmarks.common import START_TIME
    return {"wall_s": wall, "frames": src.frames, "samples": pipe.stats.samples,
            "t": a[:, 0] - START_TIME, "eta_v": a[:, 1], "eta_m": a[:, 2], "payload_kg": a[:, 3],
            "t_first": t_first}


def grade(est: dict, truth_csv: Path, settle_s: float = 20.0) -> dict:
    """Median |error| on the truth at the estimate times: eta_v, eta_m while the pump is loaded
    (true p_pump > 100 bar), payload (relative) everywhere after ``settle_s``."""
    from hydrotwin.adapters.rig.truth_file import read_truth

    tr = read_truth(truth_csv)
    t = est["t"]
    idx = np.clip(np.searchsorted(tr["t_s"], t), 0, len(tr["t_s"]) - 1)
    after = t > settle_s
    loaded = after & (tr["p_pump_bar"][idx] > 100.0)
    out = {"blocks_graded": int(np.count_nonzero(loaded))}
    for k in ("eta_v", "eta_m"):
        e = np.abs(np.asarray(est[k]) - tr[k][idx])[loaded]
        out[k] = float(np.median(e)) if len(e) else math.nan
    e = np.abs(np.asarray(est["payload_kg"]) / tr["payload_kg"][idx] - 1.0)[after]
    out["payload_rel"] = float(np.median(e)) if len(e) else math.nan
    return out


if __name__ == "__main__":
    import sys

    from benchmarks.common import bench_log, truth_path

    dur = float(sys.argv[1]) if len(sys.argv) > 1 else 30.0
    log = bench_log(dur, truth=True)
    n = naive_run(log, dur)
    f = fast_run(log)
    print("naive", n["wall_s"], grade(n, truth_path(log)))
    print("fast", f["wall_s"], grade(f, truth_path(log)))
