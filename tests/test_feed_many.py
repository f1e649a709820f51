"""A live worker's batched path against the one-chunk-at-a-time reference.

``Twin.feed_many`` (what ``serve`` hands each drain of its queue to) builds the blocks of every
chunk that is one whole block of an actuator together (``blocks.whole_blocks``); every other
chunk goes through ``feed_arrays`` as before. Fed the same chunks in the same order, it must
give the same outputs, bit for bit, as ``feed_arrays`` one chunk at a time: blocks, estimates,
events and flags. The fleet here is built from two shipped recordings (sensor faults:
dropouts, stuck readings, spikes, lost frames; nominal), one stream per actuator at its own
offset, cut mostly at block boundaries with odd cuts between; actuators start late, stop early,
go silent for longer than ``stale_s`` and come back, lose samples and repeat one.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hydrotwin.adapters.runtime.replay_source import ReplaySource
from hydrotwin.twin.actuator import ActuatorTwin, Twin, TwinConfig
from hydrotwin.twin.blocks import N_CH, BlockBuilder, BlockConfig, whole_blocks
from hydrotwin.twin.params import Params
from hydrotwin.twin.sample import SampleColumns

REC = Path(__file__).resolve().parents[1] / "recordings"


def _stream(name: str, seconds: float) -> SampleColumns:
    """The recording's first ``seconds`` of samples, its 8-bit counter unwrapped (gaps kept)."""
    parts = []
    t0 = None
    for _, c in ReplaySource(REC / name):
        t0 = c.t_s[0] if t0 is None else t0
        parts.append(c)
        if c.t_s[-1] - t0 > seconds:
            break
    raw = np.concatenate([p.seq for p in parts])
    u = np.concatenate([[0], np.cumsum(np.diff(raw) % 256)])
    t = np.concatenate([p.t_s for p in parts])
    keep = t - t0 <= seconds
    return SampleColumns("x", u[keep], t[keep] - t0, np.concatenate([p.values for p in parts])[keep],
                         np.concatenate([p.faulty for p in parts])[keep], "sender")


@pytest.fixture(scope="module")
def streams():
    return [_stream("sensor-faults.log.gz", 40.0), _stream("nominal.log.gz", 40.0)]


def _chunks(streams, seed: int) -> list[SampleColumns]:
    """Chunks of six actuators in the order a worker's queue would hold them: per round, one
    chunk of each actuator whose stream is running, mostly one to three whole blocks."""
    rng = np.random.default_rng(seed)
    per = {}
    for k in range(6):
        s = streams[k % 2]
        lo = int(rng.integers(0, 3000))  # each its own stretch of the recording
        hi = len(s) - int(rng.integers(0, 8000)) if k in (1, 4) else len(s)  # two stop early
        seq, t, v, f = s.seq[lo:hi] - s.seq[lo], s.t_s[lo:hi] + 1000.0 + 0.37 * k, s.values[lo:hi], s.faulty[lo:hi]
        if k == 2:  # a silence of 1.5 s (longer than stale_s), then the stream resumes; it
            # starts where a chunk does (every other block boundary below), and so does the
            # first chunk after it (1500 samples are whole blocks)
            at = seq[np.flatnonzero(seq % 20 == 0)[::2]]
            at = at[t[np.searchsorted(seq, at)] > t[0] + 12.0][0]
            gap = (seq >= at) & (seq < at + 1500)
            seq, t, v, f = seq[~gap], t[~gap], v[~gap], f[~gap]
        if k == 3:  # a sample sent twice (a repeat the unwrapper rejects)
            i = 5003
            seq, t = np.insert(seq, i, seq[i - 1]), np.insert(t, i, t[i - 1])
            v, f = np.insert(v, i, v[i - 1], axis=0), np.insert(f, i, f[i - 1], axis=0)
        if k == 5:  # two pauses of 0.8 s: no sample lost, the next ones sent late (the counter
            # goes on, the sender's time jumps): one where a chunk starts, one inside a block
            at = np.flatnonzero((t > t[0] + 9.0) & (seq % 40 == 0))[0]
            t = np.where(np.arange(len(t)) >= at, t + 0.8, t)
            t = np.where(t > t[0] + 20.011, t + 0.8, t)
        # cut at the block boundaries of the stream's own numbering, now and then off them
        cuts = np.flatnonzero(seq % 20 == 0)[::(1, 1, 2, 3, 1, 2)[k]]  # 1 to 3 blocks a chunk
        odd = rng.integers(1, len(seq), len(seq) // 400)
        cuts = np.unique(np.concatenate([cuts, odd, [len(seq)]]))
        cuts = cuts[cuts > 0]
        start = int(rng.integers(0, 40))  # rounds before this actuator's first chunk
        # two on the sequence clock, one of them with the wire's 8-bit counter (it wraps)
        clock = "seq" if k in (4, 5) else "sender"
        raw = seq % 256 if k == 5 else seq
        per[f"m/a{k}"] = (start, [SampleColumns(f"m/a{k}", raw[a:b], t[a:b], v[a:b], f[a:b], clock)
                                   for a, b in zip(np.r_[0, cuts[:-1]], cuts) if b > a])
    out = []
    for r in range(max(s + len(c) for s, c in per.values())):
        for name, (start, cs) in per.items():
            if 0 <= r - start < len(cs):
                out.append(cs[r - start])
    return out


def _key(outs) -> list:
    """Every output, bit for bit: the block's fields, the estimate, the events and flags."""
    key = []
    for o in outs:
        b = o.block
        arrays = tuple(None if getattr(b, f) is None else np.asarray(getattr(b, f)).tobytes()
                       for f in ("mean", "count", "faulty", "stuck", "flagged", "stuck_any", "dropped",
                                 "t_offset_s"))
        key.append((o.actuator, b.t_s, b.t_mid_s, b.first_seq, b.expected, b.received, b.spikes,
                    arrays, repr(o.estimate), repr(o.events), o.flags,
                    repr(o.baseline_leak_40c), repr(o.expected_eta_o)))
    return key


@pytest.mark.slow
@pytest.mark.parametrize("kernels", ["numpy", "numba"])
@pytest.mark.parametrize("seed", [0, 1])
def test_feed_many_gives_the_outputs_of_feed_arrays_one_by_one(streams, seed, kernels, monkeypatch):
    if kernels == "numba":
        pytest.importorskip("numba")
    alone = []  # the chunks feed_many took one at a time (ActuatorTwin._take), not in its pass
    take = ActuatorTwin._take
    monkeypatch.setattr(ActuatorTwin, "_take", lambda self, *a: alone.append(1) or take(self, *a))
    chunks = _chunks(streams, seed)
    ref, batched = Twin(Params(), TwinConfig(kernels=kernels)), Twin(Params(), TwinConfig(kernels=kernels))
    want = [_key(ref.feed_arrays(c.actuator, c.seq, c.t_s, c.values, c.faulty, c.clock))
            for c in chunks]
    rng = np.random.default_rng(100 + seed)
    got, i, whole = [], 0, 0
    alone.clear()
    while i < len(chunks):  # drains of 1 to 150 chunks: a worker's queue at any load
        n = int(rng.integers(1, 150))
        got += [_key(o) for o in batched.feed_many(chunks[i:i + n])]
        whole += sum(1 for c in chunks[i:i + n] if len(c) % 20 == 0 and c.seq[0] % 20 == 0)
        i += n
    # most were whole blocks (counted by their raw numbers: the wrapped counter's are whole
    # blocks of the twin's numbering without starting at a multiple of 20 on the wire), and
    # nearly all were taken in feed_many's pass (the rest: a stream's first, a repeat, a jump;
    # a counter's wrap at a chunk's start taken for a jump adds 0.35 %)
    assert whole > 0.7 * len(chunks)
    assert len(alone) < 0.0085 * len(chunks), len(alone) / len(chunks)  # 0.72 and 0.56 %
    assert len(got) == len(want)
    bad = [k for k, (g, w) in enumerate(zip(got, want)) if g != w]
    assert not bad, f"{len(bad)} of {len(want)} chunks differ, first {chunks[bad[0]].actuator} @ {bad[0]}"
    assert sum(len(w) for w in want) > 6 * 1000  # blocks of every actuator, estimated
    assert any("stale" in o[9] for w in want for o in w)  # a silence went stale, came back
    assert ref.summary() == batched.summary()


def _random_block_rows(rng, k: int, cfg: BlockConfig, first: int, m: int):
    """k builders' next m blocks from slot ``first``: noise, and per builder one of a stuck
    channel, missing readings (a channel missing throughout: a dropout builds up), a spike, the
    exempt value held, the sender's bits, or nothing."""
    n = cfg.block_samples * m
    seq = np.tile(np.arange(n), (k, 1)) + first
    t = seq * cfg.sample_period_s + rng.uniform(0, 1e-5, (k, n))
    level = np.array([180e5, 18e5, 0.0, 0.2, 7.5e-4, 0.01, 45.0, 157.0, 104.0])
    v = level + np.asarray(cfg.spike_floor) * rng.standard_normal((k, n, N_CH))
    kind = rng.integers(0, 6, k)
    for i in range(k):
        if kind[i] == 1:  # stuck: one value for the whole stretch (and the next, if drawn again)
            v[i, :, int(rng.integers(0, N_CH))] = 1.0
        elif kind[i] == 2:
            v[i][rng.random((n, N_CH)) < 0.2] = np.nan
            v[i, :, 4] = np.nan
        elif kind[i] == 3:
            v[i, rng.integers(0, n), rng.integers(0, N_CH)] += 1e3 * np.asarray(cfg.spike_floor)[0]
        elif kind[i] == 4:
            v[i, :, 6] = cfg.stuck_exempt[6]
    f = rng.random((k, n, N_CH)) < np.where(kind == 5, 0.1, 0.0)[:, None, None]
    return seq, t, v, f


@pytest.mark.parametrize("seed", range(4))
def test_whole_blocks_equal_each_builders_own_feed(seed):
    """Random whole blocks of many builders at once (one to three each), against each builder
    fed its own: the same blocks and the same state after (stuck runs carried across blocks,
    dropouts building up over blocks, spikes, the sender's bits, the exempt value), and a
    builder that took a partial chunk in between going the one-builder way until it is whole
    again."""
    rng = np.random.default_rng(seed)
    cfg = BlockConfig()
    k, n = 9, cfg.block_samples
    one, many = [BlockBuilder(cfg) for _ in range(k)], [BlockBuilder(cfg) for _ in range(k)]
    cut = {}  # builder -> samples of this round's first block it was fed the round before
    pos = 0
    for r in range(60):
        m = int(rng.integers(1, 4))
        seq, t, v, f = _random_block_rows(rng, k, cfg, pos, m)
        pos += m * n
        lo = [cut.pop(i, 0) for i in range(k)]
        want = [one[i].feed(seq[i, lo[i]:], t[i, lo[i]:], v[i, lo[i]:], f[i, lo[i]:]) for i in range(k)]
        idx = [i for i in range(k) if many[i].takes_whole(seq[i, lo[i]:]) == m]
        assert len(idx) == k - len([x for x in lo if x])
        got = {i: [] for i in range(k)}
        for i in set(range(k)) - set(idx):
            got[i] = many[i].feed(seq[i, lo[i]:], t[i, lo[i]:], v[i, lo[i]:], f[i, lo[i]:])
        if idx:
            for i, bl in zip(idx, whole_blocks([many[i] for i in idx], seq[idx], t[idx], v[idx], f[idx])):
                got[i] = bl
        for i in range(k):
            assert len(got[i]) == len(want[i])
            assert _block_keys(got[i]) == _block_keys(want[i]), (r, i)
        if r % 7 == 3:  # the next round's first samples early for one builder: buffered, the
            j = int(rng.integers(0, k))  # rest of its block next round, whole again after
            nxt = _random_block_rows(np.random.default_rng(r), 1, cfg, pos, 1)
            for b in (one[j], many[j]):
                assert b.feed(nxt[0][0, :3], nxt[1][0, :3], nxt[2][0, :3], nxt[3][0, :3]) == []
            cut[j] = 3
    for a, b in zip(one, many):
        assert a.repeat_rate().tobytes() == b.repeat_rate().tobytes()
        assert a.spikes_total == b.spikes_total
        for name in ("_last_val", "_last_change_t", "_run_rows", "_tot_changes", "_tot_rows",
                     "_miss", "_seen"):
            assert getattr(a, name).tobytes() == getattr(b, name).tobytes(), name


def _block_keys(blocks) -> list:
    return [(b.t_s, b.t_mid_s, b.first_seq, b.expected, b.received, b.spikes,
             tuple(None if getattr(b, f) is None else np.asarray(getattr(b, f)).tobytes()
                   for f in ("mean", "count", "faulty", "stuck", "flagged", "stuck_any", "dropped",
                             "t_offset_s")))
            for b in blocks]
