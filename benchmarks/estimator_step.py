"""Benchmark: the estimator's step alone, per block, with either kernels.

    python -m benchmarks.estimator_step [--quick] [--runs N]

The blocks of ``benchmarks.speed_targets``'s row-1 recording (10 min at 1 kHz, 30,000 blocks;
quick: 1 min) are taken once from a replay (each of the twin's outputs carries its block), then
fed to a fresh ``Estimator`` with each kernels in turn, least CPU of ``--runs`` (quick: 1). No
decoding, blocks, monitor or sinks: the EKF step and nothing else, as ``benchmarks.replay_budget``
cannot show it (its step runs between the other parts, which evict its caches). Each run's
estimates and final state are hashed: the runs of one kernels must give the same hash.
"""

from __future__ import annotations

import hashlib
import importlib.util
import math
import time

from benchmarks import common as C


class _Blocks:
    """A sink that keeps the blocks of the outputs (a silent input's ticks left out)."""

    def __init__(self) -> None:
        self.blocks: list = []

    def handle(self, outputs) -> None:
        self.blocks += [o.block for o in outputs if o.block.received > 0]

    def handle_events(self, events) -> None:
        pass

    def close(self) -> None:
        pass


def blocks_of(log) -> list:
    from hydrotwin.adapters.runtime.archive import replay_file

    sink = _Blocks()
    replay_file(log, observe=[sink], kernels="numpy")
    return sink.blocks


def time_steps(blocks: list, kernels: str) -> tuple[float, str, int]:
    """(CPU seconds, hash of the estimates and the final state, estimates made)."""
    from hydrotwin.adapters.config_files import load_config
    from hydrotwin.twin.estimator import Estimator

    params, cfg = load_config(None)
    est = Estimator(params, cfg.estimator, cfg.block.sample_period_s, cfg.block.block_samples,
                    kernels)
    step = est.step
    t0 = time.process_time()
    outs = [step(b) for b in blocks]
    cpu = time.process_time() - t0
    h = hashlib.sha256()
    made = 0
    for o in outs:
        if o is not None:
            h.update(repr(o).encode())
            made += 1
    h.update(est.x.tobytes())
    h.update(est.P.tobytes())
    return cpu, h.hexdigest()[:16], made


def main(argv=None) -> dict:
    ap = C.argparser(__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int)
    a = ap.parse_args(argv)
    runs = a.runs or (1 if a.quick else 3)
    log = C.bench_log(60.0 if a.quick else 600.0)
    blocks = blocks_of(log)
    kinds = ["numpy"] + (["numba"] if importlib.util.find_spec("numba") else [])
    best = dict.fromkeys(kinds, math.inf)
    hashes: dict[str, set] = {k: set() for k in kinds}
    made = {}
    for k in kinds:  # the kernels loaded (numba's cache) before any run is timed
        time_steps(blocks[:50], k)
    for _ in range(runs):
        for k in kinds:
            cpu, h, made[k] = time_steps(blocks, k)
            best[k] = min(best[k], cpu)
            hashes[k].add(h)
    n = len(blocks)
    figs = [C.figure(f"EKF step, {k} kernels, a block", "-", 1e6 * best[k] / n, "us", None,
                     cpu_s=best[k]) for k in kinds]
    if "numba" in best:
        figs.append(C.figure("EKF step: numba / numpy", "-", best["numba"], "s", None,
                             reference=best["numpy"], ratio=best["numba"] / best["numpy"]))
    stable = all(len(v) == 1 for v in hashes.values())
    doc = {"command": "python -m benchmarks.estimator_step" + (" --quick" if a.quick else ""),
           "log": str(log), "blocks": n, "runs": runs, "estimates": made,
           "hashes": {k: sorted(v) for k, v in hashes.items()}, "hash_stable": stable,
           "figures": figs}
    return C.publish("estimator_step", "The estimator's step alone (blocks taken once)", doc,
                     a.quick)


if __name__ == "__main__":
    main()
