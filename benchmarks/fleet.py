"""Benchmark 3: one twin worker fed over Zenoh by many actuators, then two behind a router.

    python -m benchmarks.fleet [--quick] [--actuators N] [--duration S] [--layout binary|columns|rows]
                               [--congestion block|drop] [--kernels auto|numpy|numba] [--viewer]

Topology (all loopback, scouting off): ``benchmarks/zenoh_router.py`` (the Python package's router
mode on tcp/127.0.0.1:PORT); workers ``hydrotwin serve --zenoh-mode client --zenoh-connect
ROUTER --from zenoh:hydraulics/site-a/**/telemetry --to zenoh:hydraulics/**`` (worker B:
site-b), each pinned to its own core with ``taskset`` where present; one publisher process
(``python -m benchmarks.fleet publish``) putting every actuator's samples in batches of 20 at
1 kHz real time, binary batches unless ``--layout`` says otherwise, its puts waiting where the
transport's queue is full (``--congestion drop`` for Zenoh's default). With ``--viewer`` each
worker also streams its dashboard (``hydrotwin serve --viewer``) to a Rerun gRPC server of its own
on loopback (``rerun --serve-grpc --bind 127.0.0.1``), as a fleet's condition-monitoring viewer
would get it. The publisher replays one
``hydrotwin bench --batch 20`` recording (nominal, made once) on every actuator's key: one light
process instead of N benches, so the two cores go to the twins, not to N plant simulations.

Figures: (1) one worker, N actuators (default 20) in real time: every message received,
every sample estimated, the state of every actuator kept up (its ``t`` within 0.5 s of the
newest sample published at the end), CPU of the worker under one core; (2) two workers with
N each (site-a, site-b): the real-time throughput (actuator-seconds estimated per second of
wall time) over that of (1): target >= 1.9x; and the throughput per core-second the workers
got, over (1)'s (on two cores the publisher and router run beside the workers, so that a
worker gets less than its core: this ratio is what scales).
"""

from __future__ import annotations

import json
import shutil
import signal
import sys
import tempfile
import threading
import time
import warnings
from pathlib import Path

from benchmarks import common as C

ROUTER = [C.PY, str(C.ROOT / "benchmarks" / "zenoh_router.py")]


def template(duration_s: float, layout: str = "rows") -> Path:
    """A bench recording of one actuator, 20 samples per message in ``layout`` (cached)."""
    p = C.cache_dir() / f"fleet_template_{duration_s:g}s{'' if layout == 'rows' else '_' + layout}.jsonl"
    if not p.exists():
        C.run(C.HYDROTWIN + ["bench", "--fast", "--to", str(p), "--batch", "20", "--batch-layout",
                             layout, "--duration", f"{duration_s:g}", "--actuator", "site-a/template",
                             "--overwrite", "--start-time", str(C.START_TIME)])
    return p


def load_payloads(path: Path) -> list[bytes]:
    """The recorded payloads of a ``.jsonl`` template, in order (its header skipped)."""
    from hydrotwin.adapters.zenoh.jsonl_recording import read_recording

    records, damage = read_recording(path)
    if damage:
        raise RuntimeError(f"{path}: damaged template ({damage[0]})")
    return [r.payload for r in records]


def publish_main(argv: list[str]) -> int:
    """``publish [--block] ENDPOINT TEMPLATE DURATION KEY...``: put the template's messages on
    every key, one message per key every 20 ms of wall time; prints a JSON line of what was
    sent. The puts drop where the transport's queue is full (Zenoh's default congestion
    control); ``--block`` makes them wait instead, as ``ZenohTelemetryPublisher``'s do. On two
    cores the publisher and the router share one: a moment without CPU there drops a few puts
    (0-90 of 150,000 in a run) that no worker could have seen; a wait shows in the lateness."""
    import signal

    import zenoh

    from hydrotwin.adapters.zenoh.session import SessionOptions, open_session

    block = argv[:1] == ["--block"]
    argv = argv[1:] if block else argv
    ep, tpl, dur, keys = argv[0], Path(argv[1]), float(argv[2]), argv[3:]
    payloads = load_payloads(tpl)
    n_msgs = min(len(payloads), int(round(dur / 0.02)))
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    sent = 0
    late = []
    with open_session(SessionOptions(mode="client", connect=(ep,))) as s:
        cc = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
        pubs = [s.declare_publisher(k, congestion_control=cc) for k in keys]
        deadline = time.monotonic() + 30.0  # every key matched by a worker's subscriber
        while time.monotonic() < deadline:
            if all(getattr(p.matching_status, "matching", False) for p in pubs):
                break
            time.sleep(0.05)
        time.sleep(0.5)
        t0 = time.perf_counter()
        w0 = time.time()
        for i in range(n_msgs):
            if stop.is_set():
                break
            due = t0 + i * 0.02
            d = due - time.perf_counter()
            if d > 0:
                time.sleep(d)
            late.append(time.perf_counter() - due)
            for p in pubs:
                p.put(payloads[i])
            sent += len(pubs)
        w1 = time.time()
        time.sleep(0.5)
        for p in pubs:
            p.undeclare()
    late.sort()
    print(json.dumps({"sent": sent, "messages_per_key": n_msgs if not stop.is_set() else None,
                      "keys": len(keys), "wall_start": w0, "wall_end": w1,
                      "sim_s_per_key": n_msgs * 0.02,
                      "lateness_p99_ms": 1e3 * late[int(0.99 * (len(late) - 1))] if late else None}),
          flush=True)
    return 0


class StateWatch:
    """Every state message seen (arrival wall time, actuator, t) on one client session. The
    callback only keeps the arrival time and the payload: parsing 2,000 messages a second in
    it took a few percent of a core from the workers it measures; ``states`` parses them."""

    def __init__(self, ep: str) -> None:
        from hydrotwin.adapters.zenoh.session import SessionOptions, open_session

        self._raw: list[tuple[float, bytes]] = []
        self.s = open_session(SessionOptions(mode="client", connect=(ep,))).__enter__()
        self.sub = self.s.declare_subscriber("hydraulics/**/twin/state", self._on)

    def _on(self, sample) -> None:
        self._raw.append((time.time(), sample.payload.to_bytes()))

    @property
    def states(self) -> list[tuple[float, str, float]]:
        """(arrival wall time, actuator, t) of each state message seen so far, in order."""
        out = []
        for arrived, payload in self._raw[:]:
            try:
                d = json.loads(payload)
                out.append((arrived, d["actuator"], float(d["t"])))
            except (ValueError, KeyError, TypeError):
                pass
        return out

    def get(self, expr: str, timeout_s: float = 5.0) -> dict[str, dict]:
        out = {}
        for r in self.s.get(expr, timeout=timeout_s):
            if r.ok is not None:
                d = json.loads(bytes(r.ok.payload.to_bytes()))
                out[str(r.ok.key_expr)] = d
        return out

    def close(self) -> None:
        self.sub.undeclare()
        self.s.close()


def start_router() -> tuple[C.Child, str]:
    port = C.free_port()
    r = C.Child(ROUTER + [str(port)])
    from benchmarks.live_latency import wait_listening

    if not wait_listening(port, 20):
        raise RuntimeError(f"router did not start: {r.output()[1][-500:]}")
    return r, f"tcp/127.0.0.1:{port}"


def start_viewer(save: Path) -> tuple[C.Child, str]:
    """A Rerun gRPC server on loopback (the viewer's end of ``serve --viewer``), saving what it
    receives to ``save``: its URL."""
    import rerun_cli  # the binary itself: stopping bin/rerun's wrapper would orphan the server

    port = C.free_port()
    v = C.Child([str(Path(rerun_cli.__file__).with_name("rerun")), "--serve-grpc", "--bind",
                 "127.0.0.1", "--port", str(port), "--save", str(save)])
    from benchmarks.live_latency import wait_listening

    if not wait_listening(port, 30):
        raise RuntimeError(f"rerun server did not start: {v.output()[1][-500:]}")
    return v, f"rerun+http://127.0.0.1:{port}/proxy"


def viewer_actuators(saved: Path) -> int:
    """How many actuators' payload series a viewer's server saved (read with Rerun's reader)."""
    import rerun as rr

    if not saved.exists():
        return 0
    with warnings.catch_warnings():  # a server's saved stream has no footer: read by a scan
        warnings.filterwarnings("ignore", message="RRD file has no footer")
        reader = rr.chunk.RrdReader(str(saved))
    return len({str(c.entity_path) for c in reader.stream()
                if str(c.entity_path).endswith("/payload/estimated") and not c.is_static})


def worker_cmd(ep: str, site: str, summary: Path, core: int | None,
               kernels: str | None = None, viewer: str | None = None) -> list[str]:
    cmd = C.HYDROTWIN + ["serve", "--zenoh-mode", "client", "--zenoh-connect", ep,
                         "--from", f"zenoh:hydraulics/{site}/**/telemetry",
                         "--to", "zenoh:hydraulics/**", "--summary", str(summary), "--quiet", "--overwrite"]
    if kernels:
        cmd += ["--kernels", kernels]
    if viewer:
        cmd += ["--viewer", viewer]
    if core is not None and shutil.which("taskset") and (C.machine()["cores"] or 1) > core:
        cmd = ["taskset", "-c", str(core)] + cmd
    return cmd


def fleet_run(sites: list[str], n_per_site: int, duration_s: float, pin: bool = True,
              layout: str = "binary", kernels: str | None = None, block: bool = True,
              viewer: bool = False) -> dict:
    """Router, one worker per site (each streaming to a Rerun server of its own if ``viewer``),
    one publisher for all keys (its puts waiting where the transport is full, unless not
    ``block``); returns per-worker figures."""
    tpl = template(max(duration_s, 10.0), layout)
    router, ep = start_router()
    watch = None
    workers = []
    viewers: list[C.Child] = []
    with tempfile.TemporaryDirectory(prefix="ht-fleet-") as tmp:
        try:
            for i, site in enumerate(sites):
                summ = Path(tmp) / f"{site}.json"
                url = None
                if viewer:
                    v, url = start_viewer(Path(tmp) / f"{site}.rrd")
                    viewers.append(v)
                workers.append((site, summ, C.Child(worker_cmd(ep, site, summ, i if pin else None,
                                                               kernels, url))))
            watch = StateWatch(ep)
            time.sleep(4.0)  # workers import and subscribe
            keys = [f"hydraulics/{site}/a{j:02d}/telemetry" for site in sites for j in range(n_per_site)]
            load = C.loadavg()
            cpu0 = {site: w.cpu_s() for site, _, w in workers}
            w0 = time.perf_counter()
            pub = C.Child([C.PY, "-m", "benchmarks.fleet", "publish", *(["--block"] if block else []), ep,
                           str(tpl), f"{duration_s:g}"] + keys)
            pr = pub.wait(timeout=duration_s + 60)
            w1 = time.perf_counter()
            cpu1 = {site: w.cpu_s() for site, _, w in workers}
            pubd = json.loads(pr.stdout.strip().splitlines()[-1])
            time.sleep(0.3)
            snapshot = list(watch.states)
            answers = watch.get("hydraulics/**/twin/state")
            time.sleep(1.0)
            for _, _, w in workers:
                w.stop()
            runs = {site: w.wait(timeout=120) for site, _, w in workers}
            summaries = {}
            for site, summ, _ in workers:  # a worker killed at the timeout writes none
                summaries[site] = json.loads(summ.read_text()) if summ.exists() else {
                    "error": f"no summary (rc {runs[site].rc}): {runs[site].stderr.strip()[-300:]}"}
            for v in viewers:  # what each server got: stopped (SIGINT), it has written it all
                v.stop(signal.SIGINT)
                v.wait(timeout=30)
            shown = {site: viewer_actuators(Path(tmp) / f"{site}.rrd") for site in sites} if viewer else {}
        finally:
            if watch is not None:
                watch.close()
            for _, _, w in workers:
                w.stop()
            for v in viewers:
                v.stop(signal.SIGINT)
                v.wait(timeout=30)
            router.stop()
            router.wait(timeout=10)
    # keeping up: each actuator's newest state t at the end of publishing vs the newest sample
    t_first = {}
    last = {}
    for arr, act, t in snapshot:
        t_first.setdefault(act, t)
        if arr <= pubd["wall_end"] + 0.25:
            last[act] = max(last.get(act, t), t)
    sim_pub = pubd["sim_s_per_key"]
    expected = {k.split("/")[1] + "/" + k.split("/")[2] for k in keys}
    lags = {a: (C.START_TIME + sim_pub) - last.get(a, C.START_TIME) for a in expected}
    done_s = sum(min(sim_pub, last.get(a, C.START_TIME) - C.START_TIME) for a in expected)
    per_site = {}
    for site, _, _ in workers:
        s = summaries[site]
        acts = s.get("actuators", {})
        per_site[site] = {
            "received": s.get("received"), "samples": s.get("samples"), "rejected": s.get("rejected"),
            "actuators": len(acts), "cpu_frac": (cpu1[site] - cpu0[site]) / (w1 - w0),
            "rc": runs[site].rc, "error": s.get("error"),
            "stop_s": runs[site].wall_s, "viewer_actuators": shown.get(site),
        }
    sent = pubd["sent"]
    received = sum(p["received"] or 0 for p in per_site.values())
    samples = sum(p["samples"] or 0 for p in per_site.values())
    estimated = sorted(a for s in summaries.values() for a in s.get("actuators", {}))
    return {
        "sites": sites, "actuators_per_site": n_per_site, "duration_s": duration_s, "layout": layout,
        "published": pubd, "sent": sent, "received": received,
        "samples": samples, "samples_expected": sent * 20,
        "dropped": sent - received,
        "queue_full": sum((p["rejected"] or {}).get("queue_full", 0) for p in per_site.values()),
        "estimated_once": len(estimated) == len(set(estimated)) and set(estimated) == expected,
        "query_answers": len(answers),
        "lag_s_max": max(lags.values()) if lags else None,
        "lag_s_median": C.median(lags.values()),
        "kept_up": all(v <= 0.5 for v in lags.values()),
        "throughput_act_s_per_s": done_s / (pubd["wall_end"] - pubd["wall_start"]),
        "workers": per_site, "loadavg": load, "viewer": viewer,
        "commands": {"router": " ".join(ROUTER + ["PORT"]),
                     "worker": " ".join(worker_cmd("tcp/127.0.0.1:PORT", "SITE", Path("S.json"), 0,
                                                   kernels, "rerun+http://127.0.0.1:VPORT/proxy"
                                                   if viewer else None)),
                     **({"viewer": "rerun --serve-grpc --bind 127.0.0.1 --port VPORT --save SITE.rrd"}
                        if viewer else {}),
                     "publisher": f"python -m benchmarks.fleet publish ENDPOINT {tpl} {duration_s:g} KEYS..."},
    }


def main(argv=None) -> dict:
    ap = C.argparser(__doc__.splitlines()[0])
    ap.add_argument("--actuators", type=int)
    ap.add_argument("--duration", type=float)
    ap.add_argument("--runs", type=int)
    ap.add_argument("--layout", choices=("rows", "columns", "binary"), default="binary",
                    help="the telemetry batches: arrays of objects, objects of arrays or binary "
                    "batches (default)")
    ap.add_argument("--kernels", choices=("auto", "numpy", "numba"),
                    help="the workers' EKF kernels (hydrotwin serve --kernels; default auto)")
    ap.add_argument("--congestion", choices=("drop", "block"), default="block",
                    help="the publisher's puts where the transport's queue is full: waiting "
                    "(default, as hydrotwin's own publisher does) or dropped (Zenoh's default)")
    ap.add_argument("--result", default="fleet", metavar="NAME",
                    help="write benchmarks/results/NAME.json (default fleet)")
    ap.add_argument("--viewer", action="store_true",
                    help="each worker also streams its dashboard to a loopback Rerun server")
    a = ap.parse_args(argv)
    quick = a.quick
    n = a.actuators or (4 if quick else 20)
    dur = a.duration or (8.0 if quick else 60.0)
    runs = a.runs or (1 if quick else 3)
    block = a.congestion == "block"
    one = [fleet_run(["site-a"], n, dur, layout=a.layout, kernels=a.kernels, block=block,
                     viewer=a.viewer) for _ in range(runs)]
    two = [fleet_run(["site-a", "site-b"], n, dur, layout=a.layout, kernels=a.kernels, block=block,
                     viewer=a.viewer) for _ in range(runs)]
    thr1 = C.median(r["throughput_act_s_per_s"] for r in one)
    thr2 = C.median(r["throughput_act_s_per_s"] for r in two)
    ok1 = all(r["dropped"] == 0 and r["queue_full"] == 0 and r["kept_up"] and r["estimated_once"]
              for r in one)
    ok2 = all(r["dropped"] == 0 and r["queue_full"] == 0 and r["kept_up"] and r["estimated_once"]
              for r in two)
    cpu1 = C.median(r["workers"]["site-a"]["cpu_frac"] for r in one)
    def per_core(runs: list[dict]) -> float:  # actuator-s/s per core-second the workers got
        return C.median(r["throughput_act_s_per_s"] / sum(w["cpu_frac"] for w in r["workers"].values())
                        for r in runs)

    per_core1, per_core2 = per_core(one), per_core(two)
    figs = [
        C.figure(f"1 worker: {n} actuators real time, no drops" + (" (and a viewer)" if a.viewer else ""),
                 f">= {max(n, 20)} act, 0 lost", n,
                 "actuators", ok1 and (n >= 20 or quick), throughput=thr1,
                 lag_s_max=max(r["lag_s_max"] for r in one),
                 viewer_actuators=[r["workers"]["site-a"]["viewer_actuators"] for r in one]),
        C.figure("1 worker: CPU (fraction of a core)", "< 1", cpu1, "core", cpu1 < 1.0),
        C.figure(f"2 workers (router, {n}+{n}): real time, no drops", "0 lost, kept up", 2 * n,
                 "actuators", ok2, lag_s_max=max(r["lag_s_max"] for r in two)),
        C.figure("2 workers / 1 worker: throughput", ">= 1.9x", thr2, "act-s/s", thr2 / thr1 >= 1.9,
                 reference=thr1, ratio=thr2 / thr1),
        # on two cores the publisher and the router take their share beside two workers: what
        # scales is the work per core a worker gets (two workers at 1.9x need >= 0.95x of it)
        C.figure("2 workers / 1 worker: act-s/s per core-second of the workers", ">= 0.95x",
                 per_core2, "act-s/s/core", per_core2 / per_core1 >= 0.95, reference=per_core1,
                 ratio=per_core2 / per_core1),
    ]
    doc = {"command": "python -m benchmarks.fleet" + (" --quick" if quick else "")
           + (f" --actuators {n}" if a.actuators else "") + (f" --duration {dur:g}" if a.duration else "")
           + f" --layout {a.layout}" + (f" --kernels {a.kernels}" if a.kernels else "")
           + ("" if block else " --congestion drop") + (" --viewer" if a.viewer else ""),
           "runs": runs, "layout": a.layout, "kernels": a.kernels or "auto",
           "one_worker": one, "two_workers": two, "figures": figs}
    C.write_result(a.result, doc, quick)
    C.print_table(f"Fleet over Zenoh ({dur:g} s, medians of {runs})", figs)
    return doc


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "publish":
        sys.exit(publish_main(sys.argv[2:]))
    main()
