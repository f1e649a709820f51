"""Soak the CAN frame path: a long run of random frames (valid bench frames and junk) through
``CanDecoder`` -> ``Batcher`` -> ``hydrotwin.twin.actuator.Twin``, the path ``hydrotwin serve`` takes.

    /work/venv/bin/python benchmarks/soak_frames.py                  # 1,000,000 frames
    /work/venv/bin/python benchmarks/soak_frames.py --frames 200000  # a CI-sized run

Valid frames are a simulated bench (two nodes, nominal scenario) replayed in loops with growing
time; into them go junk frames (any 11/29-bit id, lengths 0..8 and CAN FD, error and remote
frames), duplicates, seq jumps (frames left out), times going backwards, flipped bytes and
non-finite times. Prints frames/s, the reject counts, and checks: no exception escaped, every
frame is accounted for (frames = dropped by one reason + kept drive frames + 2 * samples -
half_sample, against an independent reference of the frame checks), every estimate's state
stayed finite. Exit status 0 if all hold, 1 otherwise.
"""

from __future__ import annotations

import argparse
import math
import random
import sys
import time
import traceback
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

import can  # noqa: E402

import frame_fuzz as ff  # noqa: E402
from hydrotwin.adapters.runtime.decode import Batcher, CanDecoder  # noqa: E402
from hydrotwin.twin.params import Params  # noqa: E402
from hydrotwin.twin.actuator import Twin  # noqa: E402


def frames(n: int, junk: float, seed: int, pool_s: float):
    """``n`` frames: the bench pool in loops (time shifted each loop) with junk and damage."""
    rng = random.Random(seed)
    pool = sorted(ff.bench_frames(pool_s, node=1, seed=seed) +
                  ff.bench_frames(pool_s, node=2, seed=seed + 1), key=lambda m: m.timestamp)
    loop = 0
    made = 0
    while True:
        shift = loop * (pool_s + 1.0)
        i = 0
        while i < len(pool):
            if made >= n:
                return
            r = rng.random()
            m = pool[i]
            t = m.timestamp + shift
            if r < junk:
                out = ff.junk_frame(rng, t, (1, 2))
            else:
                i += 1
                data = bytes(m.data)
                r2 = rng.random()
                if r2 < 0.001:
                    i += rng.randrange(1, 50)          # a seq jump: frames lost
                elif r2 < 0.002:
                    t -= rng.uniform(0.0, 1.0)          # time going backwards
                elif r2 < 0.004:
                    b = bytearray(data)                 # a flipped byte
                    b[rng.randrange(8)] ^= rng.randrange(1, 256)
                    data = bytes(b)
                elif r2 < 0.0041:
                    t = rng.choice((math.nan, math.inf, -math.inf))
                elif r2 < 0.0045:
                    i -= 1                              # a duplicate (sent again)
                out = can.Message(timestamp=t, arbitration_id=m.arbitration_id,
                                  is_extended_id=False, data=data)
            made += 1
            yield out
        loop += 1


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=1_000_000)
    ap.add_argument("--junk", type=float, default=0.2, help="fraction of junk frames (default 0.2)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--pool-s", type=float, default=10.0, help="seconds of bench data per loop")
    args = ap.parse_args(argv)

    t_gen = time.monotonic()
    gen = frames(args.frames, args.junk, args.seed, args.pool_s)
    first = next(gen)  # builds the pool
    print(f"bench pool built in {time.monotonic() - t_gen:.1f} s", flush=True)

    dec = CanDecoder()
    batcher = Batcher(20, "seq")
    twin = Twin(Params())
    n = samples = outputs = estimates = nonfinite = 0
    kept_drive = 0
    ref: Counter = Counter()
    last_seq: dict = {}
    escaped = None
    t0 = time.monotonic()
    try:
        batch: list = [first]
        for m in gen:
            batch.append(m)
            if len(batch) < 4096:
                continue
            s, o, e, bad = _run(batch, dec, batcher, twin)
            samples, outputs, estimates, nonfinite = samples + s, outputs + o, estimates + e, nonfinite + bad
            r, k = _reference(batch, last_seq)
            ref.update(r)
            kept_drive += k
            n += len(batch)
            batch = []
        s, o, e, bad = _run(batch, dec, batcher, twin, final=True)
        samples, outputs, estimates, nonfinite = samples + s, outputs + o, estimates + e, nonfinite + bad
        r, k = _reference(batch, last_seq)
        ref.update(r)
        kept_drive += k
        n += len(batch)
    except Exception:  # the point of the soak: report it, do not hide it
        escaped = traceback.format_exc()
    wall = time.monotonic() - t0

    rejects = dec.rejects
    twin_rejects: Counter = Counter()
    for a in twin.actuators.values():
        twin_rejects.update(a.rejects)
    ok_ref = all(rejects.get(k, 0) == ref.get(k, 0) for k in ff.DROP_REASONS)
    try:
        ff.check_accounting(n, rejects, samples, kept_drive)
        ok_acc = True
    except AssertionError:
        ok_acc = False
    taken = sum(a.samples for a in twin.actuators.values())
    ok_twin = taken + twin_rejects["seq_repeat"] + twin_rejects["seq_jump"] == samples

    print(f"{n} frames in {wall:.1f} s: {n / wall:,.0f} frames/s (decode + twin), "
          f"{samples} samples, {outputs} blocks, {estimates} estimates")
    print("decoder rejects: " + ", ".join(f"{k}={v}" for k, v in sorted(rejects.items())))
    print("twin rejects: " + (", ".join(f"{k}={v}" for k, v in sorted(twin_rejects.items())) or "none"))
    print(f"exception escaped: {'YES' if escaped else 'no'}; "
          f"drop reasons match the reference: {'yes' if ok_ref else 'NO'}; "
          f"accounting frames = dropped + kept drive + 2*samples - half_sample: {'yes' if ok_acc else 'NO'}; "
          f"twin took or counted every sample: {'yes' if ok_twin else 'NO'}; "
          f"estimates with a non-finite state: {nonfinite}")
    if escaped:
        print(escaped, file=sys.stderr)
    return 0 if (not escaped and ok_ref and ok_acc and ok_twin and nonfinite == 0) else 1


def _run(batch, dec, batcher, twin, final: bool = False) -> tuple[int, int, int, int]:
    samples = outputs = estimates = bad = 0
    got = []
    for m in batch:
        got += dec.feed(m)
    if final:
        got += dec.flush()
    samples += len(got)
    cols = batcher.add(got) + (batcher.drain() if final else [])
    outs = []
    for c in cols:
        outs += twin.feed_arrays(c.actuator, c.seq, c.t_s, c.values, c.faulty, c.clock)
    if final:
        outs += twin.flush()
    for o in outs:
        outputs += 1
        if o.estimate is not None:
            estimates += 1
            bad += bool(ff.nonfinite_state(o.estimate))
    return samples, outputs, estimates, bad


def _reference(batch, last_seq: dict) -> tuple[Counter, int]:
    """``frame_fuzz.reference_checks`` carried across batches (seq state per node stream)."""
    return ff.reference_checks(batch, last_seq)


if __name__ == "__main__":
    sys.exit(main())
