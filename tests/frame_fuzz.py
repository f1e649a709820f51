"""Shared by tests/test_fuzz.py and benchmarks/soak_frames.py: valid bench frames, junk frames, and an
independent reference of the assembler's frame checks (for the accounting invariant).

Accounting invariant (``check_accounting``), from the reason semantics in ``can_assembler``:
every frame fed is either dropped with exactly one frame-level reason (``DROP_REASONS``), or
kept. A kept HYD_DRIVE frame updates the held drive values and makes no sample; a kept
pressure/motion frame is one half of a sample. A sample made of one half counts one
``half_sample``, so

    frames = sum(rejects[r] for r in DROP_REASONS) + kept_drive + 2 * samples - half_sample

``time_backwards``, ``seq_skip``, ``fault_bit``, ``out_of_range``, ``status_reserved``,
``drive_missing`` and ``drive_stale`` do not drop frames (they note kept frames or samples).
"""

from __future__ import annotations

import math
import random
from collections import Counter

import can
import numpy as np

from hydrotwin.adapters.can.layout import DRIVE, LAYOUT, MOTION, PRESSURE, TWIN_STATE, classify_id

DROP_REASONS = ("error_frame", "remote_frame", "fd_frame", "extended_id", "unknown_id",
                "other_node", "twin_state", "wrong_length", "bad_time", "seq_repeat")
FD_LENGTHS = (12, 16, 20, 24, 32, 48, 64)
_KINDS = {LAYOUT[n].base_id: k for k, n in enumerate((PRESSURE, MOTION, DRIVE))}
_SEQ_BYTE = {k: LAYOUT[n].sig("seq").byte for k, n in enumerate((PRESSURE, MOTION, DRIVE))}


def bench_frames(seconds: float = 2.0, node: int = 1, seed: int = 0, start: float = 0.0,
                 scenario: str = "nominal") -> list[can.Message]:
    """Valid frames of a simulated bench (the plant through its sensors, DBC encoded)."""
    from hydrotwin.adapters.rig.runner import Bench, CanEncoder
    from hydrotwin.adapters.rig.scenario_files import load_scenario

    bench = Bench(scenario=load_scenario(scenario), seed=seed)
    enc = CanEncoder(node, start_time=start)
    out: list[can.Message] = []
    for chunk in bench.chunks(seconds):
        out += enc.encode(chunk)[0]
    return out


def junk_frame(rng: random.Random, t: float, nodes: tuple[int, ...] = ()) -> can.Message:
    """One random frame: any id (11 or 29 bit), length 0..8 or CAN FD, error/remote. A third
    carry an id of the contract (of one of ``nodes`` mostly, if given) with random data."""
    kind = rng.random()
    ext = rng.random() < 0.25
    aid = rng.getrandbits(29 if ext else 11)
    if rng.random() < 0.3:  # an id of the contract (some node), random payload
        node = rng.choice(nodes) if nodes and rng.random() < 0.95 else rng.randrange(128)
        aid = rng.choice(list(_KINDS) + [LAYOUT[TWIN_STATE].base_id]) + node
        ext = rng.random() < 0.05
    if kind < 0.05:
        return can.Message(timestamp=t, is_error_frame=True, arbitration_id=aid, is_extended_id=ext)
    if kind < 0.12:
        return can.Message(timestamp=t, arbitration_id=aid, is_extended_id=ext,
                           is_remote_frame=True, dlc=rng.randrange(9))
    if kind < 0.2:
        n = rng.choice(FD_LENGTHS + (8,))
        return can.Message(timestamp=t, arbitration_id=aid, is_extended_id=ext, is_fd=True,
                           data=rng.randbytes(n))
    n = 8 if rng.random() < 0.6 else rng.randrange(9)
    return can.Message(timestamp=t, arbitration_id=aid, is_extended_id=ext, data=rng.randbytes(n))


def reference_checks(msgs, last: dict | None = None) -> tuple[Counter, int]:
    """Independent reference of the frame checks: (frame-level reasons, kept drive frames).
    ``last`` (node, stream) -> seq carries the state across calls."""
    rej: Counter = Counter()
    last = {} if last is None else last
    kept_drive = 0
    for m in msgs:
        if m.is_error_frame:
            rej["error_frame"] += 1
            continue
        if m.is_remote_frame:
            rej["remote_frame"] += 1
            continue
        if m.is_fd:
            rej["fd_frame"] += 1
            continue
        if m.is_extended_id:
            rej["extended_id"] += 1
            continue
        c = classify_id(m.arbitration_id) if m.arbitration_id <= 0x7FF else None
        if c is None:
            rej["unknown_id"] += 1
            continue
        if c[0] == TWIN_STATE:
            rej["twin_state"] += 1
            continue
        if len(m.data) != 8 or m.dlc != 8:
            rej["wrong_length"] += 1
            continue
        if not math.isfinite(m.timestamp):
            rej["bad_time"] += 1
            continue
        k = _KINDS[m.arbitration_id & ~0x7F]
        seq = m.data[_SEQ_BYTE[k]]
        key = (c[1], k)
        if last.get(key) == seq:
            rej["seq_repeat"] += 1
            continue
        last[key] = seq
        kept_drive += k == 2
    return rej, kept_drive


def check_accounting(n_frames: int, rejects: Counter, n_samples: int, kept_drive: int) -> None:
    dropped = sum(rejects.get(r, 0) for r in DROP_REASONS)
    assert n_frames == dropped + kept_drive + 2 * n_samples - rejects.get("half_sample", 0), (
        n_frames, dict(rejects), n_samples, kept_drive)


# Estimate fields that are numbers once the filter has started (the filter state and what it
# derives from it; measured echoes such as p_pump_pa may be NaN when a block had no reading).
STATE_FIELDS = ("x_m", "x_sigma_m", "v_m_per_s", "payload_kg", "payload_sigma_kg", "leak_coeff",
                "leak_coeff_40c", "leak_log_sigma", "pump_leak_coeff_40c", "flow_gain")


def nonfinite_state(est) -> list[str]:
    return [f for f in STATE_FIELDS if not math.isfinite(getattr(est, f))]


def twin_feed(twin, samples, chunk: int = 20) -> int:
    """Feed samples (per actuator, in order) as columns of ``chunk``; returns outputs made."""
    from hydrotwin.adapters.runtime.decode import columns_from_samples

    by: dict[str, list] = {}
    for s in samples:
        by.setdefault(s.actuator, []).append(s)
    n = 0
    for act, lst in by.items():
        for i in range(0, len(lst), chunk):
            c = columns_from_samples(act, lst[i:i + chunk], "seq")
            n += len(twin.feed_arrays(act, c.seq, c.t_s, c.values, c.faulty, c.clock))
    return n + len(twin.flush())


def as_arrays(msgs):
    from hydrotwin.adapters.can.frame_batch import flags_of

    return flags_of(msgs)


def same_samples(a, b) -> bool:
    """Two lists of Samples equal, NaN == NaN."""
    if len(a) != len(b):
        return False
    for x, y in zip(a, b):
        if (x.actuator, x.seq, x.fault) != (y.actuator, y.seq, y.fault):
            return False
        va = np.array((x.t_s,) + x.values())
        vb = np.array((y.t_s,) + y.values())
        if not np.array_equal(va, vb, equal_nan=True):
            return False
    return True
