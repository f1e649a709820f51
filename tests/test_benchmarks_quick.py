"""Each speed-and-scale benchmark (benchmarks/, issue #5) in its --quick form: it runs, writes its JSON
with the documented fields, and the replay's fast path agrees with the naive reference
(cantools + filterpy UKF per sample) on the bench truth. No timing is asserted: the figures
depend on the machine and its load; the full runs' results are in benchmarks/results/."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import pytest

from benchmarks import common as C

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.slow
FIG_KEYS = {"name", "target", "measured", "unit", "reference", "ratio", "pass", "loadavg"}


@pytest.fixture
def results(tmp_path, monkeypatch):
    monkeypatch.setattr(C, "RESULTS", tmp_path)
    return tmp_path


def _doc(results: Path, name: str) -> dict:
    doc = json.loads((results / f"{name}.quick.json").read_text())
    assert doc["benchmark"] == name and doc["quick"] is True
    assert doc["machine"]["cores"] >= 1 and doc["machine"]["cpu"]
    assert doc["command"].startswith("python -m benchmarks.")
    assert doc["figures"]
    for f in doc["figures"]:
        assert FIG_KEYS <= set(f), f
        assert len(f["loadavg"]) == 3
    return doc


def test_replay_quick_matches_naive_reference(results):
    from benchmarks import replay_throughput

    replay_throughput.main(["--quick"])
    doc = _doc(results, "replay_throughput")
    rec = doc["recording"]
    assert rec["frames"] == 126000  # 60 s: 1000 pressure + 1000 motion + 100 drive frames a second
    assert doc["replay_summary"]["frames"] == rec["frames"]
    assert doc["replay_summary"]["samples"] == 60000 and not doc["replay_summary"]["rejected"]
    assert len(doc["replay_wall_s"]) == len(doc["read_floor_wall_s"]) == doc["runs"] >= 1
    naive, twin = doc["naive_slice"], doc["twin_slice"]
    assert naive["samples"] == int(round(naive["slice_s"] * 1000))
    # both estimators are close to the truth, and the twin at least as close as the naive UKF
    # (with a little slack: a few seconds of data)
    for k, tol in (("eta_v", 0.01), ("eta_m", 0.01), ("payload_rel", 0.05)):
        assert twin["errors"][k] < tol, (k, twin["errors"])
        assert naive["errors"][k] < 5 * tol, (k, naive["errors"])
        assert twin["errors"][k] <= naive["errors"][k] * 1.5 + 1e-4, (k, twin["errors"], naive["errors"])
    agree = doc["twin_vs_naive"]
    assert agree["eta_v"] < 0.01 and agree["eta_m"] < 0.01 and agree["payload_kg"] < 25.0, agree


def test_cost_growth_quick(results):
    from benchmarks import cost_growth

    cost_growth.main(["--quick"])
    doc = _doc(results, "cost_growth")
    assert [r["duration_s"] for r in doc["by_length"]] == [10.0, 30.0, 60.0]
    assert [r["nodes"] for r in doc["by_nodes"]] == [1, 2, 4]
    assert set(doc["exponents"]) == {"length_wall", "length_cpu", "nodes_wall", "nodes_cpu"}
    assert all(r["cpu_s"] > 0 for r in doc["by_length"] + doc["by_nodes"])


def test_merged_log_is_time_ordered_and_complete():
    log = C.merged_log(10.0, 2)
    parts = [C.bench_log(10.0, node=n, seed=n) for n in (1, 2)]
    lines = log.read_bytes().splitlines()
    assert len(lines) == sum(len(p.read_bytes().splitlines()) for p in parts)
    ts = [float(ln[1:ln.index(b")")]) for ln in lines]
    assert ts == sorted(ts)


def test_live_quick(results):
    from benchmarks import live_latency

    live_latency.main(["--quick"])
    doc = _doc(results, "live_latency")
    for kind in ("nominal", "saturated"):
        (r,) = doc["results"][kind]
        assert r["frames_sent"] > 0 and r["received"] > 0
        assert r["latency_n"] > 0 and r["latency_ms"]["p50"] > 0
        assert 0 < r["serve_cpu_frac"]
        assert set(r) >= {"queue_full", "seq_jump", "dropped", "serve_rss"}
    # the saturated run carries about 3.5 times the nominal frame rate
    n, s = doc["results"]["nominal"][0], doc["results"]["saturated"][0]
    assert 3.0 < s["frames_per_s"] / n["frames_per_s"] < 4.0


def test_fleet_quick(results):
    from benchmarks import fleet

    fleet.main(["--quick"])
    doc = _doc(results, "fleet")
    (one,), (two,) = doc["one_worker"], doc["two_workers"]
    assert one["estimated_once"] and two["estimated_once"]
    assert one["query_answers"] == 4 and two["query_answers"] == 8
    assert two["workers"]["site-a"]["actuators"] == two["workers"]["site-b"]["actuators"] == 4


def test_fleet_quick_with_a_viewer(results):
    """Each worker also streams its dashboard to a loopback Rerun server of its own, which gets
    every one of its actuators (read back from what the server saved)."""
    from benchmarks import fleet

    fleet.main(["--quick", "--viewer", "--result", "fleet_viewer"])
    doc = _doc(results, "fleet_viewer")
    (one,), (two,) = doc["one_worker"], doc["two_workers"]
    assert one["viewer"] and one["estimated_once"] and two["estimated_once"]
    assert one["workers"]["site-a"]["viewer_actuators"] == 4
    assert [w["viewer_actuators"] for w in two["workers"].values()] == [4, 4]
    assert doc["command"].endswith(" --viewer")


def test_viewer_sink_quick_streams_every_actuator_in_real_time(results):
    """The dashboard alone, 4 actuators of the template's real outputs, to a loopback Rerun
    server in real time: it keeps up, flushes by the viewer's half second (paced: each after
    the last's cost five times over), and the server saved every actuator's series."""
    from benchmarks import viewer_sink

    viewer_sink.main(["--quick"])
    doc = _doc(results, "viewer_sink")
    assert doc["actuators"] == 4 and doc["outputs_per_actuator"] == 300  # 6 s of 20 ms blocks
    assert doc["viewer_actuators"] == 4 and doc["rounds"] >= 5
    assert doc["flush_interval_s"] >= 0.5 and doc["flush_interval_s"] >= 5 * doc["flush_cost_s"]


def test_interleave_cost_quick_replays_the_same_frames_three_ways(results):
    """The interleaved log, its nodes' logs one by one and one actuator's log of their length,
    replayed in one process: every case holds the same number of frames, and the figures are
    the cases' CPU and its ratios."""
    from benchmarks import interleave_cost

    interleave_cost.main(["--quick"])
    doc = _doc(results, "interleave_cost")
    assert doc["nodes"] == 3 and doc["seconds_per_node"] == 10.0
    assert doc["frames"]["merged"] == doc["frames"]["separate"] > 0
    assert abs(doc["frames"]["one"] - doc["frames"]["merged"]) <= 0.01 * doc["frames"]["merged"]
    assert all(v > 0 for v in doc["cpu_s"].values())
    ratio = doc["figures"][2]
    assert ratio["ratio"] == pytest.approx(doc["cpu_s"]["merged"] / doc["cpu_s"]["separate"], rel=1e-3)


def test_memory_quick(results):
    from benchmarks import memory

    memory.main(["--quick"])
    doc = _doc(results, "memory")
    for part in ("replay", "live"):
        d = doc[part]
        assert d["samples"] >= 10 and math.isfinite(d["growth"]) and d["peak_mb"] > 0
        assert d["rss_series"]


def test_benchmark_command_rejects_unknown_name():
    import subprocess

    r = subprocess.run(C.HYDROTWIN + ["benchmark", "nonsense"], capture_output=True, text=True,
                       cwd=ROOT)
    assert r.returncode == 2 and "invalid choice" in r.stderr


def test_archive_replay_quick(results):
    from benchmarks import archive_replay

    archive_replay.main(["--quick", "--files", "2", "--seconds", "2"])
    doc = _doc(results, "archive_replay")
    runs = doc["runs"]
    assert runs["1 worker"]["workers"] == 1 and runs["2 workers"]["workers"] == 2
    assert runs["2 workers"]["engine"] == "dask LocalCluster"
    assert all(len(r["per_file_s"]) == 2 for r in runs.values())
    same = [f for f in doc["figures"] if f["name"].endswith("same events on every engine")]
    assert same and same[0]["pass"] is True


def test_compiled_kernels_agree_or_say_numba_is_missing(results, capsys):
    """The compiled kernels against numpy's: the same numbers per kernel, numba's import, JIT
    and cache load, and a replay with either; without numba (the fast extra), one line saying
    so and nothing written."""
    import importlib.util

    from benchmarks import compiled_kernels

    doc = compiled_kernels.main(["--quick"])
    if importlib.util.find_spec("numba") is None:
        assert doc == {} and "numba is not installed" in capsys.readouterr().out
        assert not list(results.iterdir())
        return
    doc = _doc(results, "compiled_kernels")
    assert doc["same"] is True
    names = [f["name"] for f in doc["figures"]]
    assert sum(n.startswith("scalar update") for n in names) == 3
    assert all(f["measured"] > 0 for f in doc["figures"])
    assert set(doc["replays"]) == {"numpy", "numba"}


def test_kernel_agreement_quick_compares_both_kernels_on_a_family_member(results):
    """One plant of the accuracy runs' family through twins alike but for their kernels: the
    same events and summary, and every estimate compared (none missing)."""
    pytest.importorskip("numba", reason="the fast extra")
    from benchmarks import kernel_agreement

    kernel_agreement.main(["--quick"])
    doc = _doc(results, "kernel_agreement")
    (row,) = doc["rows"]
    assert row["blocks"] > 1000 and row["same_blocks"] and row["same_events"]
    assert row["summary_diff"] == []
    assert set(row["estimates"]) == set(kernel_agreement.EST_KEYS)
    assert all(f["pass"] for f in doc["figures"])


def test_estimator_step_quick_times_the_step_alone_on_the_replays_blocks(results):
    """The step alone on a recording's blocks: every block stepped with each kernels installed
    (each gives an estimate: the recording starts with a position), and the runs of one
    kernels alike to the bit."""
    from benchmarks import estimator_step

    estimator_step.main(["--quick", "--runs", "2"])
    doc = _doc(results, "estimator_step")
    assert doc["blocks"] == 3000 and doc["hash_stable"] is True
    assert set(doc["estimates"].values()) == {3000}
    assert all(len(h) == 1 for h in doc["hashes"].values())
    assert all(f["measured"] > 0 for f in doc["figures"])


def test_worker_drain_quick_times_both_paths_to_the_same_state(results):
    """The worker's main thread by drain size: the batched path and the one-by-one reference
    leave the same service summaries, and each drain size has both figures."""
    from benchmarks import worker_drain

    worker_drain.main(["--quick"])
    doc = _doc(results, "worker_drain")
    assert doc["same_summaries"] is True and doc["actuators"] == 10
    assert len(doc["figures"]) == len(worker_drain.DRAINS)
    assert all(f["measured"] > 0 and f["reference"] > 0 for f in doc["figures"])


def test_step_stages_quick_times_every_stage_of_the_package_step(results):
    """The step by stage: the marked copy finds every stage of ``Estimator.step`` and gives each
    a time; it computes what the package's step computes (every estimate of a recording's
    blocks equal, field by field); the twin has the package's own ``Estimator`` back after; a
    boundary the estimator no longer has is one clear error, not a silent missing stage."""
    from benchmarks import estimator_step, step_stages
    from hydrotwin.twin import actuator, estimator
    from hydrotwin.twin.params import Params

    step_stages.main(["--quick"])
    doc = _doc(results, "step_stages")
    figs = {f["name"]: f["measured"] for f in doc["figures"]}
    assert [f"step stage: {k}" for k in step_stages.STAGES] == list(figs)[:-1]
    assert all(v > 0 for v in figs.values())
    assert figs["the step, its stages summed"] == pytest.approx(sum(list(figs.values())[:-1]),
                                                                 rel=1e-3)
    assert actuator.Estimator is estimator.Estimator

    blocks = estimator_step.blocks_of(C.bench_log(60.0))[:1500]
    mod = step_stages.marked_module()  # a fresh copy: no marks yet
    assert not mod._STAGE_NS and mod.Estimator is not estimator.Estimator
    marked, plain = mod.Estimator(Params()), estimator.Estimator(Params())
    for b in blocks:
        e1, e2 = marked.step(b), plain.step(b)
        assert type(e1) is type(e2) and repr(e1) == repr(e2)
    assert set(mod._STAGE_NS) == set(step_stages.STAGES)  # every mark on the path stepped

    with pytest.raises(SystemExit, match="no stage boundary"):
        step_stages.marked_source("class Estimator:\n    pass\n")


def test_replay_budget_quick_parts_add_up(results):
    """The budget's parts are measured inside real replays: they add up to the replay's CPU,
    and the twin's parts (the filter above all) cost something on every recording."""
    from benchmarks import replay_budget

    replay_budget.main(["--quick"])
    doc = _doc(results, "replay_budget")
    frees = [f for f in doc["figures"] if "without the whole twin" in f["name"]]
    assert len(frees) == 2
    for key in ("one_actuator", "ten_actuators"):
        run = doc[key]
        parts = run["parts_cpu_s"]
        assert list(parts)[0] == "start-up (a 2 s replay)" and len(parts) == 8
        assert sum(parts.values()) == pytest.approx(run["total_cpu_s"], rel=1e-9)
        # each timed part is main-thread CPU of the long replay less the short one's: within the
        # long replay's main thread (the start-up, another process, may exceed a short recording's
        # whole replay in a slow spell)
        long_main = run["raw"]["long"]["main_thread"]
        assert all(parts[label] <= long_main for label in replay_budget.LABELS), parts
        assert run["plain_cpu_s"] > 0 and run["timers_cpu_s"] == pytest.approx(run["total_cpu_s"] - run["plain_cpu_s"])
        assert parts["EKF step"] > 0 and parts["blocks"] > 0 and run["read_cpu_s"] > 0
        assert run["raw"]["long"]["ekf"] > run["raw"]["short"]["ekf"] > 0
        # the floor: the third-party packages the replay imported, alone, in a process of its own
        floor = run["floor"]
        # (a .log replay reads arrays and the DBC's kept parse: neither python-can nor cantools)
        assert {"numpy", "rerun"} <= set(floor["modules"])
        assert not {"can", "cantools", "asammdf"} & set(floor["modules"]), floor["modules"]
        assert "hydrotwin" not in floor["modules"] and floor["cpu_s"] > 0
        assert run["blocks"] > 0 and floor["budget_left_us_per_block"] == pytest.approx(
            (run["budget_cpu_s"] - floor["cpu_s"]) / run["blocks"] * 1e6)
        free = frees[("one_actuator", "ten_actuators").index(key)]
        assert free["part_cpu_s"] == pytest.approx(sum(parts[k] for k in replay_budget.TWIN_LABELS))


def test_replay_budget_a_floor_above_the_budget_leaves_no_pipeline_fast_enough():
    """Where the imports alone cost more than 0.4x the read, the per-block figure fails with no
    ratio (the budget left is negative: a negative ratio would read as met)."""
    from benchmarks import replay_budget

    doc = {"total_cpu_s": 4.0, "plain_cpu_s": 3.9, "read_cpu_s": 4.0, "budget_cpu_s": 1.6,
           "blocks": 1000, "parts_cpu_s": {"start-up (a 2 s replay)": 2.0},
           "floor": {"cpu_s": 1.8, "budget_left_us_per_block": -200.0,
                     "replay_us_per_block": 2100.0}}
    last = replay_budget.figures("T", doc)[-1]
    assert last["pass"] is False and last["ratio"] is None and last["reference"] == -200.0


def test_replay_budget_the_whole_twin_free_takes_its_four_parts_and_nothing_else():
    """The bound a compiled twin could at best reach: the replay less the filter's, the
    monitor's, the blocks' and the twin's rest's share, against the read; the start-up, the
    sink, Rerun's threads and the decode stay in it."""
    from benchmarks import replay_budget

    parts = {"start-up (a 2 s replay)": 1.5, "EKF step": 1.0, "envelope monitor": 0.25,
             "blocks": 0.5, "twin, rest": 0.125, "rrd, Python side": 0.5, "Rerun's threads": 0.25,
             "read, decode, other": 0.5}
    doc = {"total_cpu_s": 4.625, "plain_cpu_s": 4.5, "read_cpu_s": 5.0, "budget_cpu_s": 2.0,
           "blocks": 1000, "parts_cpu_s": parts,
           "floor": {"cpu_s": 1.25, "budget_left_us_per_block": 750.0, "replay_us_per_block": 3250.0}}
    fig = next(f for f in replay_budget.figures("T", doc) if "without the whole twin" in f["name"])
    assert replay_budget.TWIN_LABELS == ("EKF step", "envelope monitor", "blocks", "twin, rest")
    # its share of the timed replay (1.875 of 4.625 s) off the plain replay's 4.5 s
    rest = 4.5 * (1 - 1.875 / 4.625)
    assert fig["measured"] == pytest.approx(rest, rel=1e-4) and fig["reference"] == 5.0
    assert fig["ratio"] == pytest.approx(rest / 5.0, rel=1e-4)
    assert fig["part_cpu_s"] == 1.875 and fig["pass"] is None
    ekf = next(f for f in replay_budget.figures("T", doc) if f["name"].startswith("... without EKF step"))
    assert ekf["measured"] == pytest.approx(4.5 * (1 - 1.0 / 4.625), rel=1e-4)


def test_a_childs_wall_time_is_taken_when_it_ends_not_at_the_next_sample():
    """The wall time of a child comes from its reaping, not from the poll after it: a poll
    between samples made every wall time a multiple of the sampling period (a replay's read
    taken with a 1 s period was up to 1 s long). 0.3 s of sleep sampled every 5 s."""
    r = C.run([sys.executable, "-c", "import time; time.sleep(0.3)"], every_s=5.0)
    assert r.rc == 0 and 0.3 <= r.wall_s < 2.5, r.wall_s
    assert r.cpu_s is not None and r.cpu_s < r.wall_s + 1.0


def test_a_stopped_child_is_reaped_with_its_signal():
    import signal

    c = C.Child([sys.executable, "-c", "import time; time.sleep(30)"])
    c.stop(signal.SIGTERM)
    r = c.wait(timeout=20)
    assert r.rc == -signal.SIGTERM and r.wall_s < 20
    c.stop()  # a child already reaped: nothing to signal, no error
