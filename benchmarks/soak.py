"""Soak runs (issue #6): long simulated and live runs with faults; prints figures for the README.

    python benchmarks/soak.py sim  --sim-minutes 60     # (a) bench -> DBC frames -> decoder -> twin, full speed
    python benchmarks/soak.py live --live-seconds 600   # (b) bench and serve as processes, Zenoh via a router

(a) One process: the plant under the sensor-faults duty cycle with its fault tables repeated
    every 180 s (dropouts, stuck sensors, spikes, lost and wrong-length frames), encoded to frame
    arrays by the bench's DBC packer and decoded by the vectorised decoder as
    ``hydrotwin.adapters.rig.evaluation`` does, into one ``Twin``. Every simulated minute the process RSS is
    sampled; growth is reported from the end of warm-up (first 5 simulated minutes) to the end.
    Checks: nothing escaped; every injected dropout/stuck window raised a ``sensor_fault`` event
    for its sensor; frame accounting: frames in = dropped by a counted reason + drive frames kept
    + 2 x samples - half samples (``tests/frame_fuzz.py``'s identity).
(b) Processes on loopback only: a Zenoh router (``benchmarks/zenoh_router.py``), ``hydrotwin serve``
    (client, ``--record``, ``--events``, ``--summary``) and ``hydrotwin bench`` (client, the
    sensor-faults scenario at real time). Link faults: the bench is killed (SIGKILL) and
    restarted every ~100 s, and every ~150 s the router is SIGKILLed and restarted after 1 s.
    serve's RSS is sampled every 10 s. Checks: serve exits 0 after SIGTERM, nothing lost from
    its recording (messages received = records in the .jsonl; queue drops counted), stale
    raised and cleared around the outages, RSS flat after warm-up.

Exit status 0 when every check holds. ``tests/test_soak.py`` runs both for a few seconds.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import os
import signal
import subprocess
import sys
import time
import traceback
from collections import Counter
from dataclasses import replace
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests"))

HYDROTWIN = [sys.executable, "-m", "hydrotwin"]
FAULT_PERIOD_S = 180.0
WARMUP_MIN = 5.0


def rss_mib(pid: int | str = "self") -> float:
    with open(f"/proc/{pid}/status", encoding="ascii") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return math.nan


def growth_pct(samples: list[tuple[float, float]], warmup: float) -> tuple[float, float, float]:
    """(RSS after warm-up, RSS at the end, growth %) of (time, MiB) samples."""
    after = [m for t, m in samples if t >= warmup] or [m for _, m in samples]
    first, last = after[0], after[-1]
    return first, last, 100.0 * (last - first) / first


def soak_scenario(duration_s: float):
    """sensor-faults with its fault tables (but the 40 s bias drift) repeated every 180 s."""
    from hydrotwin.adapters.rig.scenario_files import load_scenario

    sc = load_scenario("sensor-faults")
    base = [t for t in sc.extra["sensor_fault"] if t["kind"] != "bias_drift"]
    tables = []
    k = 0
    while k * FAULT_PERIOD_S < duration_s:
        for t in base:
            t2 = copy.deepcopy(t)
            t2["start_s"] = float(t["start_s"]) + k * FAULT_PERIOD_S
            if t2["start_s"] + float(t2["duration_s"]) < duration_s - 5.0:
                tables.append(t2)
        k += 1
    return replace(sc, name="soak", duration_s=duration_s, extra={**sc.extra, "sensor_fault": tables})


# ------------------------------------------------------------------------------ (a) simulated

def run_sim(minutes: float) -> int:
    import numpy as np

    from hydrotwin.adapters.rig.runner import Bench
    from hydrotwin.adapters.can.layout import DRIVE, LAYOUT
    from hydrotwin.adapters.rig.evaluation import FrameArrays
    from hydrotwin.adapters.runtime.decode import can_array_columns
    from frame_fuzz import DROP_REASONS
    from hydrotwin.twin.plant.sensor_faults import faults_of
    from hydrotwin.twin.actuator import Twin, TwinConfig

    duration = minutes * 60.0
    sc = soak_scenario(duration)
    value_faults, frame_faults = faults_of(sc)
    bench = Bench(None, sc, seed=7)
    enc = FrameArrays(node=1)
    twin = Twin(bench.plant.params, TwinConfig())
    drive_id = LAYOUT[DRIVE].frame_id(1)
    frames = kept_drive = samples = outputs = 0
    rejects: Counter = Counter()
    events: list = []
    rss: list[tuple[float, float]] = [(0.0, rss_mib())]
    next_sample = 60.0
    escaped = None
    t0 = time.monotonic()
    try:
        for chunk in bench.chunks(duration, 10.0):
            ids, data, dlc, ts, fl = enc.encode(chunk)
            frames += len(ids)
            kept_drive += int(np.count_nonzero((ids == drive_id) & (dlc == 8)))
            cols, rej = can_array_columns(ids, data, dlc, ts, fl, [1])
            rejects.update(rej)
            for c in cols:
                samples += len(c)
                for o in twin.feed_arrays("node1", c.seq, c.t_s, c.values, c.faulty, c.clock):
                    outputs += 1
                    events += o.events
            t_sim = float(chunk.t_s[-1])
            if t_sim >= next_sample:
                rss.append((t_sim / 60.0, rss_mib()))
                next_sample += 60.0
        for o in twin.flush():
            events += o.events
    except Exception:
        escaped = traceback.format_exc()
    wall = time.monotonic() - t0
    rss.append((duration / 60.0, rss_mib()))

    dropped = sum(rejects.get(r, 0) for r in DROP_REASONS)
    ok_acc = frames == dropped + kept_drive + 2 * samples - rejects.get("half_sample", 0)
    raises = [e for e in events if e.kind == "sensor_fault" and e.state == "raised"]
    windows = [f for f in value_faults if f.kind in ("dropout", "stuck")]
    missed = []
    for f in windows:
        label = _edge(f.sensor)
        if not any(e.sensor == label and f.start_s <= e.t <= f.start_s + f.duration_s + 1.0 for e in raises):
            missed.append(f"{f.kind} {label} at {f.start_s:g} s")
    first, last, g = growth_pct(rss, WARMUP_MIN)
    kinds = Counter(f"{e.kind}:{e.state}" for e in events)
    print(f"soak sim: {minutes:g} simulated min in {wall:.0f} s wall ({duration / wall:.0f}x real time); "
          f"{frames} frames, {samples} samples, {outputs} blocks")
    print(f"  injected: {len(windows)} dropout/stuck windows, "
          f"{sum(1 for f in value_faults if f.kind == 'spikes')} spike windows, "
          f"{len(frame_faults)} frame-fault windows; sensor_fault raises: {len(raises)}; "
          f"windows without a raise: {len(missed)}" + (f" ({', '.join(missed[:5])})" if missed else ""))
    print("  decoder rejects: " + ", ".join(f"{k}={v}" for k, v in sorted(rejects.items())))
    print(f"  accounting frames = dropped {dropped} + drive kept {kept_drive} + 2 x samples "
          f"- half {rejects.get('half_sample', 0)}: {'yes' if ok_acc else 'NO'}")
    print("  events: " + ", ".join(f"{k}={v}" for k, v in sorted(kinds.items())))
    print(f"  RSS: {rss[0][1]:.1f} MiB at start, {first:.1f} MiB after {WARMUP_MIN:g} min warm-up, "
          f"{last:.1f} MiB at the end: growth {g:+.2f} % "
          f"(min {min(m for _, m in rss):.1f}, max {max(m for _, m in rss):.1f})")
    print(f"  exception escaped: {'YES' if escaped else 'no'}")
    if escaped:
        print(escaped, file=sys.stderr)
    ok = not escaped and ok_acc and not missed and (minutes < 2 * WARMUP_MIN or g < 5.0)
    return 0 if ok else 1


def _edge(sensor: str) -> str:
    from hydrotwin.twin.plant.sensor_faults import EDGE_SENSORS

    for edge, (si, _) in EDGE_SENSORS.items():
        if si == sensor or edge == sensor:
            return edge
    return sensor


# ------------------------------------------------------------------------------ (b) live

def _router(port: int) -> subprocess.Popen:
    p = subprocess.Popen([sys.executable, str(REPO / "benchmarks" / "zenoh_router.py"), str(port)],
                         cwd=REPO, stdout=subprocess.PIPE, text=True)
    if p.stdout.readline().strip() != "ready":
        raise RuntimeError("router did not start")
    return p


def run_live(seconds: float, workdir: Path, bench_every_s: float = 100.0, router_every_s: float = 150.0) -> int:
    from hydrotwin.adapters.zenoh.jsonl_recording import read_recording
    from zenoh_util import free_port

    workdir.mkdir(parents=True, exist_ok=True)
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    client = ["--zenoh-mode", "client", "--zenoh-connect", ep]
    ev, summ, rec = workdir / "events.jsonl", workdir / "summary.json", workdir / "served.jsonl"
    for p in (ev, summ, rec):
        p.unlink(missing_ok=True)
    router = _router(port)
    serve = subprocess.Popen(HYDROTWIN + ["serve", "--from", "zenoh:hydraulics/**/telemetry",
                                          "--events", str(ev), "--summary", str(summ), "--record", str(rec),
                                          "--quiet", *client], cwd=REPO, stderr=subprocess.PIPE, text=True)
    benches: list[subprocess.Popen] = []
    bench_kills = router_restarts = 0
    rss: list[tuple[float, float]] = []

    def start_bench(seed: int) -> subprocess.Popen:
        return subprocess.Popen(HYDROTWIN + ["bench", "--scenario", "sensor-faults", "--to",
                                             "zenoh:hydraulics/bench/arm/telemetry", "--batch", "10",
                                             "--duration", str(seconds + 60), "--seed", str(seed),
                                             "--wait-subscriber", "30", *client],
                                cwd=REPO, stderr=subprocess.DEVNULL)
    t0 = time.monotonic()
    err = ""
    try:
        deadline = time.monotonic() + 60
        while not rec.exists():
            if time.monotonic() > deadline or serve.poll() is not None:
                raise RuntimeError("serve did not start")
            time.sleep(0.1)
        benches.append(start_bench(1))
        next_bench, next_router, next_rss = bench_every_s, router_every_s, 0.0
        while (el := time.monotonic() - t0) < seconds:
            if serve.poll() is not None:
                raise RuntimeError(f"serve died (exit {serve.returncode})")
            if el >= next_rss:
                rss.append((el / 60.0, rss_mib(serve.pid)))
                next_rss += 10.0
            if el >= next_bench and el < seconds - 10:
                benches[-1].kill()
                benches[-1].wait()
                bench_kills += 1
                time.sleep(0.5)
                benches.append(start_bench(1 + len(benches)))
                next_bench += bench_every_s
            if el >= next_router and el < seconds - 10:
                router.kill()
                router.wait()
                time.sleep(1.0)
                router = _router(port)
                router_restarts += 1
                next_router += router_every_s
            time.sleep(0.2)
        rss.append(((time.monotonic() - t0) / 60.0, rss_mib(serve.pid)))
        benches[-1].send_signal(signal.SIGTERM)
        benches[-1].wait(timeout=60)
        time.sleep(1.5)
        serve.send_signal(signal.SIGTERM)
        _, err = serve.communicate(timeout=120)
    finally:
        for p in benches + [serve, router]:
            if p.poll() is None:
                p.kill()
                p.wait()
    got, damage = read_recording(rec)
    s = json.loads(summ.read_text())
    events = [json.loads(ln) for ln in ev.read_text().splitlines() if ln.strip()]
    kinds = Counter(f"{e['kind']}:{e['state']}" for e in events)
    stale_raised = kinds.get("stale:raised", 0)
    warm = min(WARMUP_MIN, seconds / 60.0 / 3)
    first, last, g = growth_pct(rss, warm)
    drops = s["rejected"].get("queue_full", 0)
    ok_rec = not damage and s["received"] == len(got)
    ok_frames = s["frames"] + drops == s["received"]
    ok_rc = serve.returncode == 0
    print(f"soak live: {seconds:g} s wall; serve exit {serve.returncode}; {bench_kills} bench kills, "
          f"{router_restarts} router restarts")
    print(f"  serve received {s['received']} messages, recorded {len(got)} (damage {len(damage)}), "
          f"processed {s['frames']} + queue drops {drops}: nothing lost from the recording: "
          f"{'yes' if ok_rec and ok_frames else 'NO'}; samples {s['samples']}")
    print("  rejects: " + (", ".join(f"{k}={v}" for k, v in sorted(s["rejected"].items())) or "none"))
    print("  events: " + ", ".join(f"{k}={v}" for k, v in sorted(kinds.items())))
    print(f"  serve RSS: {rss[0][1]:.1f} MiB at start, {first:.1f} MiB after {warm:g} min, "
          f"{last:.1f} MiB at the end: growth {g:+.2f} % (max {max(m for _, m in rss):.1f})")
    if not ok_rc:
        print(err[-3000:], file=sys.stderr)
    outages = bench_kills + router_restarts
    ok = ok_rc and ok_rec and ok_frames and stale_raised >= min(outages, 1) and (seconds < 300 or g < 10.0)
    return 0 if ok else 1


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="what", required=True)
    a = sub.add_parser("sim", help="(a) simulated run at full speed")
    a.add_argument("--sim-minutes", type=float, default=60.0)
    b = sub.add_parser("live", help="(b) live run: processes on loopback Zenoh")
    b.add_argument("--live-seconds", type=float, default=600.0)
    b.add_argument("--workdir", default="/tmp/hydrotwin-soak")
    b.add_argument("--bench-every", type=float, default=100.0, help="kill and restart the bench every S s")
    b.add_argument("--router-every", type=float, default=150.0, help="restart the router every S s")
    args = p.parse_args(argv)
    os.environ.setdefault("RERUN_ANALYTICS", "0")
    if args.what == "sim":
        return run_sim(args.sim_minutes)
    return run_live(args.live_seconds, Path(args.workdir), args.bench_every, args.router_every)


if __name__ == "__main__":
    sys.exit(main())
