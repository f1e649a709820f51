"""Benchmark 2: the live twin on a real bus, bench and twin in separate processes.

    python -m benchmarks.live_latency [--quick] [--duration S]

The bus is python-can udp_multicast pinned to loopback (``hydrotwin.adapters.can.bus``: IP_MULTICAST_IF
127.0.0.1, TTL 0) on a group of its own. Three processes:

- ``hydrotwin serve --from can:udp_multicast:G --to zenoh:hydraulics/** --zenoh-listen
  tcp/127.0.0.1:P --summary S`` (the twin; its state goes out on Zenoh at 10 Hz with ``t``);
- ``hydrotwin bench --to can:udp_multicast:G --duration D [--speed X]`` (1 kHz x ~2.1 frames;
  ``--speed 3.5`` gives ~7,400 frames/s, a saturated 1 Mbit/s bus);
- this script, the observer: on the bus it keeps the kernel receive time of every motion frame
  (the last frame of a sample), on Zenoh the arrival time of every state. A state "includes"
  the sample its ``t`` names (the newest sample of the block it was made from: the twin's CAN
  time is t0 + seq x 1 ms from the first sample, so sample k = round((t - t0) / 1 ms), t0 the
  first pressure frame's receive time here). Latency = state arrival - that motion frame's
  receive time, both on this host's CLOCK_REALTIME.

Checks: no frame dropped (serve's ``received`` == bench's frames sent, no ``queue_full``, no
``seq_jump``), latency p99 <= 5 ms at nominal rate, twin CPU < 50 % of a core at nominal.
"""

from __future__ import annotations

import json
import random
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from benchmarks import common as C


class Observer:
    """Motion-frame receive times from the bus and state arrival times from Zenoh."""

    def __init__(self, can_addr: str, zenoh_ep: str, node: int = 1) -> None:
        from hydrotwin.adapters.can.bus import open_bus
        from hydrotwin.adapters.can.layout import LAYOUT, MOTION, PRESSURE

        self.bus = open_bus(can_addr)
        self.motion_id = LAYOUT[MOTION].frame_id(node)
        self.pressure_id = LAYOUT[PRESSURE].frame_id(node)
        self.t0: float | None = None
        self.motion_ts: list[float] = []
        self.states: list[tuple[float, float]] = []  # (arrival, state t)
        self.frames = 0
        self.stop = threading.Event()
        self.th = threading.Thread(target=self._rx, daemon=True)
        self.zenoh_ep = zenoh_ep
        self.session = None
        self.sub = None

    def _rx(self) -> None:
        while not self.stop.is_set():
            msg = self.bus.recv(0.1)
            if msg is None:
                continue
            self.frames += 1
            if msg.arbitration_id == self.motion_id:
                self.motion_ts.append(msg.timestamp)
            elif self.t0 is None and msg.arbitration_id == self.pressure_id:
                self.t0 = msg.timestamp

    def _on_state(self, sample) -> None:
        now = time.time()
        try:
            t = json.loads(bytes(sample.payload.to_bytes()))["t"]
        except (ValueError, KeyError, TypeError):
            return
        self.states.append((now, float(t)))

    def start(self) -> None:
        import sys

        from hydrotwin.adapters.zenoh.session import SessionOptions, open_session

        sys.setswitchinterval(1e-4)  # the arrival stamp must not wait 5 ms for the GIL

        self.th.start()
        # the twin may take a few seconds to import and listen: retry the connect
        self.session = open_session(SessionOptions(mode="peer", connect=(self.zenoh_ep,),
                                                   listen=("tcp/127.0.0.1:0",))).__enter__()
        self.sub = self.session.declare_subscriber("hydraulics/**/twin/state", self._on_state)

    def close(self) -> None:
        self.stop.set()
        self.th.join(2.0)
        self.bus.shutdown()
        if self.sub is not None:
            self.sub.undeclare()
        if self.session is not None:
            self.session.close()

    def latencies_ms(self) -> np.ndarray:
        if self.t0 is None or not self.states:
            return np.empty(0)
        mts = np.asarray(self.motion_ts)
        arr = np.array([a for a, _ in self.states])
        k = np.rint((np.array([t for _, t in self.states]) - self.t0) / 1e-3).astype(np.int64)
        ok = (k >= 0) & (k < len(mts))
        return (arr[ok] - mts[k[ok]]) * 1e3


def wait_listening(port: int, timeout_s: float = 30.0) -> bool:
    import socket

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        with socket.socket() as s:
            s.settimeout(0.2)
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return True
        time.sleep(0.1)
    return False


def live_run(duration_s: float, speed: float = 1.0, rss_every_s: float = 1.0, rrd: bool = False,
             extra_serve: list[str] | None = None) -> dict:
    """One bench -> bus -> serve run; returns frames, drops, latency, CPU and RSS of serve."""
    group = f"239.74.{random.randint(1, 254)}.{random.randint(1, 254)}"
    can_addr = f"can:udp_multicast:{group}"
    port = C.free_port()
    ep = f"tcp/127.0.0.1:{port}"
    with tempfile.TemporaryDirectory(prefix="ht-live-") as tmp:
        summ = Path(tmp) / "summary.json"
        serve_cmd = C.HYDROTWIN + ["serve", "--from", can_addr, "--to", "zenoh:hydraulics/**",
                                   "--zenoh-listen", ep, "--summary", str(summ), "--quiet", "--overwrite"]
        if rrd:
            serve_cmd += ["--rrd", str(Path(tmp) / "live.rrd"), "--events", str(Path(tmp) / "e.jsonl")]
        serve_cmd += extra_serve or []
        bench_cmd = C.HYDROTWIN + ["bench", "--to", can_addr, "--duration", f"{duration_s:g}",
                                   "--speed", f"{speed:g}"]
        serve = C.Child(serve_cmd)
        obs = Observer(can_addr, ep)
        try:
            if not wait_listening(port):
                raise RuntimeError(f"serve did not listen on {ep}: {serve.output()[1][-500:]}")
            obs.start()
            time.sleep(1.0)
            load = C.loadavg()
            cpu0, w0 = serve.cpu_s(), time.perf_counter()
            bench = C.Child(bench_cmd)
            rss = []
            while bench.poll() is None:
                rss.append((time.perf_counter() - w0, C.proc_rss_mb(serve.pid)))
                time.sleep(rss_every_s if len(rss) > 3 else 0.2)
            cpu1, w1 = serve.cpu_s(), time.perf_counter()
            b_out, b_err = bench.output()
            time.sleep(1.0)  # the last frames and states
            serve.stop()
            r = serve.wait(timeout=30)
        finally:
            obs.close()
            serve.stop()
        if r.rc != 0:
            raise RuntimeError(f"serve exited {r.rc}: {r.stderr[-800:]}")
        summary = json.loads(summ.read_text())
    import re

    m = re.search(r"(\d+) samples, (\d+) frames", b_err)
    sent = int(m.group(2)) if m else -1
    late = re.search(r"lateness p99 ([0-9.]+) ms", b_err)
    lat = obs.latencies_ms()
    rej = summary.get("rejected", {})
    return {
        "duration_s": duration_s, "speed": speed, "frames_sent": sent,
        "frames_per_s": sent * speed / duration_s if sent > 0 else None,
        "received": summary.get("received"), "observer_frames": obs.frames,
        "samples": summary.get("samples"), "rejected": rej,
        "queue_full": rej.get("queue_full", 0), "seq_jump": rej.get("seq_jump", 0),
        "dropped": (sent - summary.get("received", 0)) if sent >= 0 else None,
        "states": len(obs.states), "latency_n": int(len(lat)),
        "latency_ms": {"p50": _pct(lat, 50), "p90": _pct(lat, 90), "p99": _pct(lat, 99),
                       "max": float(lat.max()) if len(lat) else None,
                       "min": float(lat.min()) if len(lat) else None},
        "serve_cpu_frac": (cpu1 - cpu0) / (w1 - w0), "bench_cpu_s": bench.rusage_cpu,
        "bench_line": b_err.strip().splitlines()[-1] if b_err.strip() else "",
        "bench_lateness_p99_ms": float(late.group(1)) if late else None,
        "serve_rss": C.growth(rss, 0.2), "rss_series": [(round(t, 1), round(v, 1)) for t, v in rss],
        "loadavg": load, "serve_cmd": " ".join(serve_cmd), "bench_cmd": " ".join(bench_cmd),
    }


def _pct(x, q):
    return float(np.percentile(x, q)) if len(x) else None


def main(argv=None) -> dict:
    ap = C.argparser(__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float)
    ap.add_argument("--runs", type=int)
    a = ap.parse_args(argv)
    quick = a.quick
    dur = a.duration or (10.0 if quick else 60.0)
    runs = a.runs or (1 if quick else 3)
    res = {"nominal": [], "saturated": []}
    for _ in range(runs):
        res["nominal"].append(live_run(dur, 1.0))
        res["saturated"].append(live_run(dur, 3.5))
    figs = []
    for kind, rs in res.items():
        drops = max((r["dropped"] or 0) + r["queue_full"] + r["seq_jump"] for r in rs)
        fps = C.median(r["frames_per_s"] for r in rs)
        figs.append(C.figure(f"{kind}: frames lost (worst of {len(rs)})", "0", drops, "frames",
                             drops == 0, frames_per_s=fps))
        p99 = C.median(r["latency_ms"]["p99"] for r in rs)
        p50 = C.median(r["latency_ms"]["p50"] for r in rs)
        figs.append(C.figure(f"{kind}: latency p99 frame->state", "<= 5 ms" if kind == "nominal" else "-",
                             p99, "ms", (p99 <= 5.0) if kind == "nominal" else None, p50_ms=p50))
        cpu = C.median(r["serve_cpu_frac"] for r in rs)
        figs.append(C.figure(f"{kind}: twin CPU (fraction of a core)",
                             "< 0.5" if kind == "nominal" else "-", cpu, "core",
                             (cpu < 0.5) if kind == "nominal" else None))
    doc = {"command": "python -m benchmarks.live_latency" + (" --quick" if quick else ""),
           "duration_s": dur, "runs": runs, "results": res, "figures": figs}
    C.write_result("live_latency", doc, quick)
    C.print_table(f"Live: bench -> udp_multicast (loopback) -> serve -> Zenoh state ({dur:g} s, "
                  f"medians of {runs})", figs)
    return doc


if __name__ == "__main__":
    main()
