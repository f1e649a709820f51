"""``hydrotwin demo``: bench and twin in one process on python-can's virtual bus, no set-up."""

from __future__ import annotations

import argparse
import os
import threading
import time
from pathlib import Path

from hydrotwin.adapters.rig.runner import Bench, CanEncoder, run_bench
from hydrotwin.adapters.can.bus import open_bus
from hydrotwin.adapters.cli.outputs import add_overwrite_argument, check_outputs, rrd_outputs
from hydrotwin.adapters.config_files import load_params
from hydrotwin.adapters.errors import UserError
from hydrotwin.adapters.runtime.pipeline import write_json
from hydrotwin.adapters.rig.scenario_files import load_scenario
from hydrotwin.adapters.cli.commands.replay_cmd import print_result
from hydrotwin.adapters.cli.commands.serve_cmd import Service

HELP = "Bench and twin on a virtual CAN bus: a scenario end to end, with its dashboard."


def add_arguments(p) -> None:
    p.add_argument("--scenario", default="seal-failure", help="scenario name or TOML file (default seal-failure)")
    p.add_argument("--out", default="hydrotwin-demo", metavar="DIR", help="output folder (default ./hydrotwin-demo)")
    p.add_argument("--duration", type=float, metavar="S", help="simulated seconds (default: the scenario's)")
    p.add_argument("--seed", type=int, default=1, help="seed of the bench's sensor noise and faults (default 1)")
    p.add_argument("--speed", type=float, metavar="X", help="times real time (default: as fast as possible)")
    p.add_argument("--config", metavar="FILE", help="TOML config for the plant and the twin")
    add_overwrite_argument(p)


def run(args) -> int:
    out = Path(args.out)
    files = {"rrd": out / "twin.rrd", "events": out / "events.jsonl",
             "telemetry": out / "telemetry.log", "summary": out / "summary.json"}
    earlier = [*rrd_outputs(files["rrd"]), *(f for k, f in files.items() if k != "rrd")]
    if out.is_file():
        raise UserError(f"{out}: is a file, expected the output folder (--out DIR)")
    check_outputs(earlier, args.overwrite)  # one policy: an earlier demo's files need --overwrite
    scenario = load_scenario(args.scenario)
    params = load_params(args.config)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UserError(f"{out}: cannot create the output folder: {exc.strerror}") from None
    channel = f"hydrotwin-demo-{os.getpid()}"
    address = f"can:virtual:{channel}"
    for f in earlier:
        if f.exists():
            f.unlink()
    ns = argparse.Namespace(
        sources=[address], targets=[address], config=args.config, baseline=None,
        save_baseline=None, events=str(files["events"]), rrd=str(files["rrd"]), summary=None,
        node=None, viewer=None, record=str(files["telemetry"]), duration=None, queue=2_000_000,
        quiet=True, overwrite=True, zenoh_config=None, zenoh_mode="peer", zenoh_listen=None, zenoh_connect=None)
    svc = Service(ns, wall_watchdog=args.speed is not None)
    bench = Bench(params, scenario, seed=args.seed)
    bus = open_bus(address, preserve_timestamps=True)
    start = 1.8e9
    enc = CanEncoder(node=1, start_time=start)
    stats = {}
    t0 = time.monotonic()

    def drive() -> None:
        try:
            stats["bench"] = run_bench(bench, enc, [bus.send], duration_s=args.duration,
                                       speed=args.speed)
        finally:
            sent = enc.frames
            # the twin has everything once its receive thread has taken every frame we sent
            while svc.threads[0].received < sent and not svc.stop.is_set():
                time.sleep(0.05)
            while not svc.q.empty() and not svc.stop.is_set():
                time.sleep(0.05)
            svc.stop.set()

    th = threading.Thread(target=drive, name="demo-bench", daemon=True)
    th.start()
    try:
        summary = svc.run()
    finally:
        svc.stop.set()
        th.join(timeout=10)
        bus.shutdown()
    summary["wall_s"] = round(time.monotonic() - t0, 2)
    write_json(files["summary"], summary)
    print(f"hydrotwin demo: scenario {scenario.name}, {stats['bench'].line() if 'bench' in stats else ''}")
    print_result(summary)
    print("\nwrote:")
    for k, f in files.items():
        print(f"  {k:<10} {f}")
    print("\nopen the dashboard:  rerun " + str(files["rrd"]))
    print("  in a browser (loopback only):  rerun --serve-web --bind 127.0.0.1 --web-viewer-port 9090 "
          + str(files["rrd"]) + "   then open http://127.0.0.1:9090")
    print("replay the telemetry: hydrotwin replay " + str(files["telemetry"]) + " --fast")
    return 0
