"""Shared by the serve end-to-end tests: a bench run pushed through ``serve``'s ``Service``."""

from __future__ import annotations

import threading
import time

from hydrotwin.adapters.rig.runner import run_bench


def serve_bench(svc, bench, encoder, bus, duration_s: float) -> dict:
    """Run ``svc`` while ``bench`` sends ``duration_s`` of frames on ``bus`` as fast as it can;
    stop once every frame sent was received and the queue is empty. The service's summary."""

    def drive():
        run_bench(bench, encoder, [bus.send], duration_s=duration_s, speed=None)
        while svc.threads[0].received < encoder.frames:
            time.sleep(0.05)
        while not svc.q.empty():
            time.sleep(0.05)
        time.sleep(0.3)
        svc.stop.set()

    th = threading.Thread(target=drive, daemon=True)
    th.start()
    summary = svc.run()
    th.join(10)
    return summary
