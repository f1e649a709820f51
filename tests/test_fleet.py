"""A fleet on loopback Zenoh, every part its own process: a router (benchmarks/zenoh_router.py), two
twin workers split by key expression (site-a, site-b), several ``hydrotwin bench`` publishers.
Every actuator is estimated by exactly one worker, and a ``get hydraulics/**/twin/state`` from
another session answers for every actuator."""

from __future__ import annotations

import json
import time

import pytest

from benchmarks import common as C
from benchmarks.fleet import StateWatch, start_router, worker_cmd

ACTUATORS = ("site-a/a1", "site-a/a2", "site-b/b1", "site-b/b2", "site-b/b3")


@pytest.mark.slow
def test_router_two_workers_several_benches(tmp_path):
    router, ep = start_router()
    workers, benches, watch = {}, [], None
    try:
        for site in ("site-a", "site-b"):
            workers[site] = C.Child(worker_cmd(ep, site, tmp_path / f"{site}.json", None))
        watch = StateWatch(ep)
        for k, act in enumerate(ACTUATORS):  # every batch layout, on each worker
            benches.append(C.Child(C.HYDROTWIN + [
                "bench", "--to", "zenoh:hydraulics/**", "--actuator", act, "--batch", "20",
                "--batch-layout", ("rows", "binary", "columns", "rows", "binary")[k],
                "--duration", "6", "--zenoh-mode", "client", "--zenoh-connect", ep,
                "--wait-subscriber", "20"]))
        for b in benches:
            assert b.wait(timeout=120).rc == 0, b.output()[1]
        time.sleep(0.5)
        answers = {}
        deadline = time.monotonic() + 20
        while len(answers) < len(ACTUATORS) and time.monotonic() < deadline:
            answers = watch.get("hydraulics/**/twin/state")
            time.sleep(0.2)
        for w in workers.values():
            w.stop()
        runs = {s: w.wait(timeout=60) for s, w in workers.items()}
    finally:
        if watch is not None:
            watch.close()
        for c in benches + list(workers.values()):
            c.stop()
        router.stop()
        router.wait(timeout=10)
    assert all(r.rc == 0 for r in runs.values()), {s: r.stderr[-500:] for s, r in runs.items()}
    sums = {s: json.loads((tmp_path / f"{s}.json").read_text()) for s in workers}
    assert all(not d["rejected"] and d["samples"] > 0 for d in sums.values())  # every layout read
    est = {s: set(d["actuators"]) for s, d in sums.items()}
    assert est["site-a"] == {"site-a/a1", "site-a/a2"}
    assert est["site-b"] == {"site-b/b1", "site-b/b2", "site-b/b3"}
    assert not est["site-a"] & est["site-b"]  # exactly once
    assert set(answers) == {f"hydraulics/{a}/twin/state" for a in ACTUATORS}
    for key, st in answers.items():
        assert st["actuator"] == key.split("/", 1)[1].rsplit("/twin", 1)[0]
        assert st["eta_v"] is not None and "recent_alarms" in st
