"""Replay through a mapped DBC against the built-in contract, for the same number of frames.

    python benchmarks/mapped_replay.py [--frames N] [--repeat K] [--block-ms MS] [--json FILE]

Two candump ``.log`` recordings of the nominal scenario with the same number of frames: the
built-in 1 kHz contract (``hydrotwin bench``), and the example J1939 machine
(configs/example-j1939.toml: 100 Hz and 10 Hz messages, +-0.5 ms jitter, engine traffic beside
it). Each is replayed as ``hydrotwin replay --fast`` does (ReplaySource -> Pipeline -> twin,
events and summary), median of ``--repeat`` runs of each, interleaved. Target: mapped <= 1.5x.
By default the machine's blocks grow towards ``min_block_samples`` (10) samples of its rate,
to no more than the dp/dt window over ``min_window_blocks``: 50 ms at 100 Hz. ``--block-ms MS``:
exactly MS ms blocks at its rate instead
(``[blocks] block_samples = MS``, ``min_block_samples = 1``; the built-in contract keeps its
20 ms).
"""

from __future__ import annotations

import argparse
import itertools
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _write_first(path: Path, frames: int, chunks, encoder) -> int:
    """The first ``frames`` frames ``encoder`` makes of ``chunks``, written to ``path``."""
    from hydrotwin.adapters.can.recordings import CanRecordingWriter

    n = 0
    with CanRecordingWriter(path, overwrite=True) as w:
        for chunk in chunks:
            for m in encoder.encode(chunk)[0][:frames - n]:
                w.write(m)
                n += 1
            if n >= frames:
                break
    return n


def write_builtin(path: Path, frames: int) -> int:
    from hydrotwin.adapters.rig.runner import Bench, CanEncoder
    from hydrotwin.adapters.rig.scenario_files import load_builtin

    bench = Bench(None, load_builtin("nominal"), seed=1)
    return _write_first(path, frames, bench.chunks(frames / 2100.0 + 1.0, 1.0), CanEncoder(1, 0.0))


def write_machine(path: Path, frames: int, machine) -> int:
    from hydrotwin.adapters.can.machine_encoder import MachineEncoder, machine_resolutions
    from hydrotwin.adapters.rig.runner import Bench, dbc_resolutions
    from hydrotwin.adapters.rig.scenario_files import load_builtin

    bench = Bench(None, load_builtin("nominal"), seed=1,
                  resolution={**dbc_resolutions(), **machine_resolutions(machine)})
    enc = MachineEncoder(machine, 0.0, sa=0x21, jitter_s=0.0005, other_traffic=True, seed=1)
    forever = itertools.chain.from_iterable(bench.chunks(10.0, 1.0) for _ in itertools.count())
    return _write_first(path, frames, forever, enc)


def replay(path: Path, config: str | None) -> tuple[float, dict]:
    from hydrotwin.adapters.config_files import load_config
    from hydrotwin.adapters.runtime.pipeline import Pipeline
    from hydrotwin.adapters.runtime.replay_source import ReplaySource
    from hydrotwin.twin.actuator import Twin

    t0 = time.perf_counter()
    params, cfg = load_config(config)
    twin = Twin(params, cfg)
    src = ReplaySource(path, None, config=config, twin=twin)
    pipe = Pipeline(twin, [])
    for _t, cols in src:
        pipe.push(cols)
    pipe.finish()
    s = pipe.summary(src.rejects, src.frames)
    return time.perf_counter() - t0, s


def read_decode(path: Path, config: str | None) -> tuple[float, int]:
    """Read and decode only (ReplaySource without the twin): (seconds, samples)."""
    from hydrotwin.adapters.runtime.replay_source import ReplaySource

    t0 = time.perf_counter()
    n = 0
    for _t, cols in ReplaySource(path, None, config=config):
        n += len(cols)
    return time.perf_counter() - t0, n


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=126_000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--block-ms", type=int, metavar="MS", help="the machine's blocks, exactly (default: the twin's: 20 ms grown towards 10 samples, to at most 50 ms: 50 ms at 100 Hz)")
    ap.add_argument("--json", metavar="FILE")
    a = ap.parse_args()
    from hydrotwin.adapters.can.machine import load_machine

    cfg = str(ROOT / "configs" / "example-j1939.toml")
    machine = load_machine(cfg)
    with tempfile.TemporaryDirectory() as d:
        if a.block_ms:  # the example config with longer blocks, its DBC by absolute path
            text = Path(cfg).read_text().replace('dbc = "example-j1939.dbc"',
                                                 f'dbc = "{(ROOT / "configs" / "example-j1939.dbc").as_posix()}"')
            cfg = str(Path(d) / "blocks.toml")
            Path(cfg).write_text(text + f"\n[blocks]\nblock_samples = {a.block_ms}\nmin_block_samples = 1\n")
        pb, pm = Path(d) / "builtin.log", Path(d) / "machine.log"
        nb, nm = write_builtin(pb, a.frames), write_machine(pm, a.frames, machine)
        tb, tm, db, dm = [], [], [], []
        for _ in range(a.repeat):
            t, sb = replay(pb, None)
            tb.append(t)
            t, sm = replay(pm, cfg)
            tm.append(t)
            db.append(read_decode(pb, None)[0])
            dm.append(read_decode(pm, cfg)[0])
    b, m = statistics.median(tb), statistics.median(tm)
    ratio = m / b
    d_b, d_m = statistics.median(db), statistics.median(dm)
    print(f"| read + decode only (no twin), {nm:,} frames | <= 1.5x the built-in contract | {d_m:.2f} s "
          f"({nm / d_m / 1e3:.0f} k frames/s) | built-in: {d_b:.2f} s ({nb / d_b / 1e3:.0f} k frames/s) | "
          f"{d_m / d_b:.2f}x | {'yes' if d_m / d_b <= 1.5 else 'NO'} |")
    print(f"| replay through a mapped DBC (J1939, 100 Hz + 10 Hz, engine traffic), {nm:,} frames | "
          f"<= 1.5x the built-in contract | {m:.2f} s ({nm / m / 1e3:.0f} k frames/s, {sm['samples']:,} samples) | "
          f"built-in contract, {nb:,} frames: {b:.2f} s ({sb['samples']:,} samples) | {ratio:.2f}x | "
          f"{'yes' if ratio <= 1.5 else 'NO'} |")
    rt_m, rt_b = sm["sim_time_s"] / m, sb["sim_time_s"] / b
    print(f"| the same replays per second of data | - | mapped {sm['sim_time_s']:.0f} s of data: {rt_m:.0f}x real time | "
          f"built-in {sb['sim_time_s']:.0f} s of data: {rt_b:.0f}x real time | {rt_b / rt_m:.2f}x | - |")
    if a.json:
        Path(a.json).write_text(json.dumps({
            "command": "python benchmarks/mapped_replay.py" + (f" --frames {a.frames}" if a.frames != 126_000 else "")
                       + (f" --block-ms {a.block_ms}" if a.block_ms else ""),
            "block_ms": a.block_ms or "default (5 samples: 50 ms at 100 Hz)",
            "frames": {"builtin": nb, "mapped": nm}, "builtin_s": tb, "mapped_s": tm,
            "decode_builtin_s": db, "decode_mapped_s": dm, "decode_ratio": d_m / d_b,
            "samples": {"builtin": sb["samples"], "mapped": sm["samples"]},
            "data_s": {"builtin": sb["sim_time_s"], "mapped": sm["sim_time_s"]},
            "ratio": ratio, "holds": ratio <= 1.5}, indent=1) + "\n")
    return 0 if ratio <= 1.5 else 1


if __name__ == "__main__":
    sys.exit(main())
