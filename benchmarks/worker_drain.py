"""Benchmark: a live worker's main thread, CPU per message, by how many messages a drain holds.

    python -m benchmarks.worker_drain [--quick] [--actuators N] [--runs N]

``hydrotwin serve``'s main thread takes what its receive threads queued, all of it at once
(``Service._process``: decode, batch, twin, the state sink). A worker that keeps up drains about
one message per actuator (the publisher's 20 ms); one that falls behind drains more, and each
costs less (the twin's per-call work spread over more samples) until it catches up. This
times that loop in-process, no transport: N actuators (default 100) of the fleet benchmark's
binary batches (20 samples, 1 kHz), drains of 1, 2 and 4 messages of each, the Zenoh state sink
publishing on a loopback session nobody listens to. Two paths side by side, in turn:

- ``batched``: the worker as it runs (``decode_columns_many``, ``Pipeline.push_many``: a drain's
  messages decoded together, the blocks of its whole-block chunks built in one pass);
- ``one by one``: the same drains taken a message at a time (``decode_columns`` and
  ``Pipeline.push`` per chunk), the way serve took them before.

Both give the same state (checked: the summaries of the two services must be equal). Least
CPU of ``--runs`` (quick: 1 run, 10 actuators, 2 s). Figures: us a message and the core 100
actuators at 1 kHz would take at that cost (main thread only: Zenoh's and the receive thread's
few percent come on top, ``benchmarks.fleet`` measures the whole process).
"""

from __future__ import annotations

import math
import time

from benchmarks import common as C

DRAINS = (1, 2, 4)


def _service(argv_extra: list[str]):
    from hydrotwin.adapters.cli.commands import serve_cmd
    from hydrotwin.adapters.cli.main import build_parser

    args = build_parser("serve").parse_args(
        ["serve", "--from", "zenoh:hydraulics/**/telemetry", "--to", "zenoh:hydraulics/**",
         "--zenoh-mode", "peer", "--zenoh-listen", "tcp/127.0.0.1:0", "--quiet", "--duration", "1",
         *argv_extra])
    return serve_cmd.Service(args)


def one_by_one(svc, items) -> None:
    """``Service._process`` a message at a time: the reference path."""
    now = time.monotonic()
    dec, batcher, pipe = svc.decoders["zenoh"], svc.batchers["zenoh"], svc.pipe
    for _, rec in items:
        pipe.stats.frames += 1
        got = dec.feed_columns(rec)
        for s in got:
            svc.last_rx[s.actuator] = now
        for cols in batcher.add(got):
            pipe.push(cols)
    for cols in batcher.drain():
        pipe.push(cols)


def run(pay: list[bytes], n: int, seconds: float, per: int, batched: bool) -> tuple[float, dict]:
    """(CPU seconds a message, the service's summary) for drains of ``per`` messages of each
    of ``n`` actuators over ``seconds`` of data (the first second not timed), the messages
    ``pay`` of the fleet's template."""
    from hydrotwin.adapters.zenoh.telemetry import ZenohRecord

    svc = _service([])
    try:
        keys = [f"hydraulics/site-a/a{j:03d}/telemetry" for j in range(n)]
        rounds = int(seconds * 50) // per * per
        drains = [[("zenoh", ZenohRecord(0.0, k, pay[r + q])) for q in range(per) for k in keys]
                  for r in range(0, rounds, per)]
        warm = max(1, 50 // per)
        take = svc._process if batched else (lambda items: one_by_one(svc, items))
        for d in drains[:warm]:
            take(d)
        t0 = time.process_time()
        for d in drains[warm:]:
            take(d)
        cpu = time.process_time() - t0
        msgs = (len(drains) - warm) * per * n
        summary = svc.pipe.summary()
        summary.pop("wall_s")  # the one field that differs between the paths
        return cpu / msgs, summary
    finally:
        svc.pipe.finish()
        from hydrotwin.adapters.zenoh.session import release

        release(session=svc.session)


def drain_options(name: str, doc: str, argv, runs: int, seconds: float):
    """A drain benchmark's options (``--quick``: 1 run, 10 actuators, 2 s of data; else 100
    actuators, ``runs`` runs, ``seconds`` of data) and the fleet's binary messages:
    (args, actuators, runs, seconds, payloads, the command as typed)."""
    ap = C.argparser(doc.splitlines()[0])
    ap.add_argument("--actuators", type=int)
    ap.add_argument("--runs", type=int)
    a = ap.parse_args(argv)
    n = a.actuators or (10 if a.quick else 100)
    runs = a.runs or (1 if a.quick else runs)
    seconds = 2.0 if a.quick else seconds
    from benchmarks import fleet as F

    pay = F.load_payloads(F.template(max(10.0, seconds + 1.0), "binary"))
    command = (f"python -m benchmarks.{name}" + (" --quick" if a.quick else "")
               + (f" --actuators {a.actuators}" if a.actuators else ""))
    return a, n, runs, seconds, pay, command


def main(argv=None) -> dict:
    a, n, runs, seconds, pay, command = drain_options("worker_drain", __doc__, argv, 3, 8.0)
    best = {(per, b): math.inf for per in DRAINS for b in (True, False)}
    same = True
    for _ in range(runs):
        for per in DRAINS:
            got = {}
            for b in (True, False):
                cost, summary = run(pay, n, seconds, per, b)
                best[per, b] = min(best[per, b], cost)
                got[b] = summary
            same = same and got[True] == got[False]
    figs = []
    for per in DRAINS:
        new, ref = best[per, True], best[per, False]
        figs.append(C.figure(f"{per} message(s) of each a drain: us a message", "-", 1e6 * new, "us",
                             None, reference=1e6 * ref, ratio=new / ref,
                             core_at_100=new * 100 * 50, core_at_100_one_by_one=ref * 100 * 50))
    doc = {"command": command, "actuators": n, "seconds": seconds, "runs": runs, "same_summaries": same,
           "figures": figs}
    return C.publish("worker_drain", "A live worker's main thread by drain size (batched vs one by one)",
                     doc, a.quick)


if __name__ == "__main__":
    main()
