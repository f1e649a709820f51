"""Benchmark: the Rerun dashboard alone, streaming a fleet to a viewer in real time.

    python -m benchmarks.viewer_sink [--quick] [--actuators N] [--seconds S] [--result NAME]

What ``hydrotwin serve --viewer`` adds to a worker: the twin's outputs of N actuators (default
100; the fleet benchmark's template, one actuator's bench run through the twin once and its
outputs given N names) pushed to ``RerunDashboard(url=...)`` one 20 ms batch of every actuator at
a time, in real time, to a Rerun gRPC server on loopback (``rerun --serve-grpc --bind
127.0.0.1``, run by ``benchmarks.fleet.start_viewer``). Figures, over the second half of the
run (the first has the static scenes, the blueprint and Rerun's first imports): the process's
CPU (the sink's main-thread work and Rerun's encoding threads) and the main thread's alone, as a
fraction of a core; the time between the ends of two paced flushes (how late a viewer's series
are) and what one costs; how far behind real time the pushes ended; and every actuator's
series in what the server saved. Quick: 4 actuators, 6 s.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

from benchmarks import common as C


class _Collect:
    """A sink keeping the twin's outputs (the Sink protocol)."""

    def __init__(self) -> None:
        self.outputs: list = []

    def handle(self, outputs) -> None:
        self.outputs.extend(outputs)

    def handle_events(self, events) -> None:
        pass

    def close(self) -> None:
        pass


def template_outputs(seconds: float) -> list:
    """One actuator's outputs over ``seconds`` of the fleet's template, with their derived
    quantities computed (each is then shared by N names, as N identical machines)."""
    from benchmarks import fleet as F
    from benchmarks.worker_drain import _service
    from hydrotwin.adapters.zenoh.session import release
    from hydrotwin.adapters.zenoh.telemetry import ZenohRecord

    pay = F.load_payloads(F.template(max(10.0, seconds + 1.0), "binary"))
    svc = _service([])
    sink = _Collect()
    svc.pipe.sinks.append(sink)
    try:
        key = "hydraulics/site-a/template/telemetry"
        for i in range(int(seconds * 50)):
            svc._process([("zenoh", ZenohRecord(0.0, key, pay[i]))])
    finally:
        svc.pipe.finish()
        release(session=svc.session)
    for o in sink.outputs:
        o.derived  # noqa: B018 - computed once, shared by the copies
    return sink.outputs


def stream(outs: list, n: int, save: Path) -> dict:
    """Push ``outs`` as ``n`` actuators in real time to a loopback server; the figures."""
    from benchmarks import fleet as F
    from hydrotwin.adapters.rerun.sink import RerunDashboard
    from hydrotwin.twin.actuator import Output

    names = [f"site-a/a{j:03d}" for j in range(n)]
    batches = [[Output(a, o.block, o.estimate, [], o.flags, o.baseline_leak_40c, o.expected_eta_o,
                       o.derived) for a in names] for o in outs]
    ends: list[tuple[float, float]] = []

    class Timed(RerunDashboard):
        def _flush_slice(self) -> None:
            super()._flush_slice()
            if not self._round:
                ends.append((time.perf_counter(), self._round_cost))

    server, url = F.start_viewer(save)
    try:
        d = Timed(url=url, source="viewer-sink-benchmark")
        w0 = time.perf_counter()
        half = len(batches) // 2
        for k, b in enumerate(batches):
            due = w0 + 0.02 * (k + 1)
            while (dt := due - time.perf_counter()) > 0:
                time.sleep(dt)
            d.push_many(b)
            if k == half:
                h = (time.process_time(), time.thread_time(), time.perf_counter())
        p1, m1, w1 = time.process_time(), time.thread_time(), time.perf_counter()
        d.close()
    finally:
        import signal

        server.stop(signal.SIGINT)
        server.wait(timeout=30)
    late = [e for e in ends if e[0] >= h[2]]
    gaps = [b[0] - a[0] for a, b in zip(late, late[1:])]
    return {"core": (p1 - h[0]) / (w1 - h[2]), "main_thread_core": (m1 - h[1]) / (w1 - h[2]),
            "flush_interval_s": statistics.median(gaps) if gaps else None,
            "flush_cost_s": statistics.median(c for _, c in late) if late else None,
            "behind_s": w1 - w0 - 0.02 * len(batches), "rounds": len(ends),
            "viewer_actuators": F.viewer_actuators(save)}


def main(argv=None) -> dict:
    ap = C.argparser(__doc__.splitlines()[0])
    ap.add_argument("--actuators", type=int)
    ap.add_argument("--seconds", type=float)
    ap.add_argument("--result", default="viewer_sink", metavar="NAME",
                    help="write benchmarks/results/NAME.json (default viewer_sink)")
    a = ap.parse_args(argv)
    n = a.actuators or (4 if a.quick else 100)
    seconds = a.seconds or (6.0 if a.quick else 30.0)
    outs = template_outputs(seconds)
    with tempfile.TemporaryDirectory(prefix="ht-viewer-") as tmp:
        r = stream(outs, n, Path(tmp) / "server.rrd")
    figs = [C.figure(f"{n} actuators to a viewer: CPU, second half", "-", r["core"], "core", None,
                     main_thread_core=r["main_thread_core"], core_per_actuator=r["core"] / n),
            C.figure("... between two flushes (a viewer's series this late)", "-",
                     r["flush_interval_s"], "s", None, flush_cost_s=r["flush_cost_s"]),
            C.figure("... behind real time at the end", "< 0.1 s", r["behind_s"], "s",
                     r["behind_s"] < 0.1),
            C.figure("... actuators in the server's saved stream", f"= {n}",
                     r["viewer_actuators"], "actuators", r["viewer_actuators"] == n)]
    doc = {"command": "python -m benchmarks.viewer_sink" + (" --quick" if a.quick else "")
           + (f" --actuators {a.actuators}" if a.actuators else "")
           + (f" --seconds {a.seconds:g}" if a.seconds else ""),
           "actuators": n, "seconds": seconds, "outputs_per_actuator": len(outs), **r,
           "figures": figs}
    return C.publish(a.result, "The Rerun dashboard streaming a fleet to a viewer", doc, a.quick)


if __name__ == "__main__":
    main()
