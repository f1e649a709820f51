"""Archive replay: many recordings on a real Dask LocalCluster (loopback, dashboard off) give
the events and summaries of replaying each file alone, one table, verdict diffs, and a damaged
file or a dying worker reported in the table while the rest completes."""

import contextlib
import gzip
import io
import json
import os
import shutil
from pathlib import Path

import pytest

from hydrotwin.adapters.cli.main import main
from hydrotwin.adapters.errors import UserError
from hydrotwin.adapters.runtime import archive as ar

distributed = pytest.importorskip("distributed")

pytestmark = pytest.mark.xdist_group("archive")  # one worker process: one shared cluster

RECORDINGS = Path(__file__).resolve().parent.parent / "recordings"


def cli(*argv) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main([str(a) for a in argv])
    return rc, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def archive_dir(tmp_path_factory) -> Path:
    """Two shipped recordings and a damaged one (cut mid-line, a garbage line, then more)."""
    d = tmp_path_factory.mktemp("archive")
    for name in ("nominal.log.gz", "seal-failure.log.gz"):
        shutil.copy(RECORDINGS / name, d / name)
    text = gzip.decompress((RECORDINGS / "nominal.log.gz").read_bytes()).decode()
    lines = text.splitlines(keepends=True)
    cut = "".join(lines[:20000])
    (d / "damaged.log").write_text(cut + lines[20000][:17] + "\nnot a frame\n" + "".join(lines[20001:40000]))
    return d


@pytest.fixture(scope="module")
def solo(archive_dir, tmp_path_factory) -> dict:
    """Each recording replayed alone by ``hydrotwin replay FILE``: {name: (events, summary)}."""
    out = tmp_path_factory.mktemp("solo")
    res = {}
    for p in sorted(archive_dir.iterdir()):
        stem = ar.strip_suffix(p.name)
        ev, su = out / f"{stem}.events.jsonl", out / f"{stem}.summary.json"
        rc, _, _ = cli("replay", p, "--fast", "--quiet", "--events", ev, "--summary", su)
        assert rc == (3 if stem == "damaged" else 0)
        res[p.name] = (ev.read_text(), strip_wall(json.loads(su.read_text())))
    return res


@pytest.fixture(scope="module")
def cluster():
    """An 'existing' cluster for --dask: two worker processes on loopback."""
    c = ar.local_cluster(2)
    try:
        yield c
    finally:
        c.close()


def strip_wall(summary: dict) -> dict:
    return {k: v for k, v in summary.items() if k != "wall_s"}


def check_same_as_solo(table: dict, solo: dict) -> None:
    assert [f["recording"] for f in table["files"]] == sorted(solo)
    for f in table["files"]:
        events, summary = solo[f["recording"]]
        assert Path(f["events"]).read_text() == events
        assert strip_wall(json.loads(Path(f["summary"]).read_text())) == summary
        assert f["status"] == ("damaged" if f["recording"] == "damaged.log" else "ok")
        assert f["frames"] == summary["frames"] and f["samples"] == summary["samples"]
    rows = {(r["recording"], r["actuator"]): r for r in table["rows"]}
    seal = rows[("seal-failure.log.gz", "node1")]
    assert seal["verdict"] == "alarm" and seal["raised"] == {"leakage": "alarm"}
    assert seal["leak_coeff_40c"] == solo["seal-failure.log.gz"][1]["actuators"]["node1"]["leak_coeff_40c"]
    assert rows[("nominal.log.gz", "node1")]["verdict"] == "ok"
    assert rows[("damaged.log", "node1")]["status"] == "damaged"


def test_local_cluster_matches_each_file_replayed_alone(archive_dir, solo, tmp_path):
    out = tmp_path / "out"
    rc, stdout, err = cli("replay", archive_dir, "--workers", 2, "--out", out)
    assert rc == 3, err  # one damaged file: exit 3 after the rest
    assert "1 of 3 recordings not ok" in err and "damaged.log" in err and len(err.splitlines()) == 1
    table = json.loads((out / "archive-summary.json").read_text())
    assert table["engine"] == "dask LocalCluster" and table["workers"] == 2
    check_same_as_solo(table, solo)
    assert "seal-failure.log.gz" in stdout and "leakage alarm" in stdout


def test_existing_cluster_by_address_and_glob(archive_dir, solo, cluster, tmp_path):
    out = tmp_path / "out"
    rc, _, err = cli("replay", archive_dir / "*.log*", "--dask", cluster.scheduler_address,
                     "--out", out, "--summary", tmp_path / "table.json", "--quiet")
    assert rc == 3, err
    table = json.loads((tmp_path / "table.json").read_text())
    assert table["engine"].startswith("dask tcp://127.0.0.1:")
    check_same_as_solo(table, solo)


def test_a_worker_that_dies_is_a_row_and_the_rest_completes(archive_dir, solo, cluster, tmp_path):
    shutil.copy(archive_dir / "nominal.log.gz", tmp_path / "kills-its-worker.log.gz")
    paths = [archive_dir / "nominal.log.gz", tmp_path / "kills-its-worker.log.gz",
             archive_dir / "seal-failure.log.gz"]
    jobs = ar.make_jobs(paths, tmp_path / "out")
    (tmp_path / "out").mkdir()

    def task(job):  # pickled by value (a local function): the worker process really exits
        if job.recording.startswith("kills"):
            os._exit(1)
        return ar.run_job(job)

    with distributed.Client(cluster.scheduler_address) as client:
        entries, _ = ar.run_dask(jobs, client, task)
    assert [e["status"] for e in entries] == ["ok", "worker died", "ok"]
    assert "died" in entries[1]["message"]
    for e in (entries[0], entries[2]):
        assert Path(e["events"]).read_text() == solo[e["recording"]][0]
    table = ar.table(ar.ArchiveRun(entries, "test", 2, 0.0, 0.0))
    dead = [r for r in table["rows"] if r["recording"] == "kills-its-worker.log.gz"]
    assert dead == [{"recording": "kills-its-worker.log.gz", "actuator": None,
                     "status": "worker died", "verdict": None}]
    assert table["not_ok"] == 1


def test_diff_lists_the_verdicts_a_new_calibration_changes(archive_dir, tmp_path):
    files = [archive_dir / "nominal.log.gz", archive_dir / "seal-failure.log.gz"]
    rc, _, err = cli("replay", *files, "--out", tmp_path / "old", "--quiet")
    assert rc == 0, err
    old = tmp_path / "old" / "archive-summary.json"
    # same calibration: nothing changed
    rc, stdout, _ = cli("replay", *files, "--out", tmp_path / "same", "--diff", old)
    assert rc == 0 and f"no verdict changed against {old}" in stdout
    # leakage alarm only at 30x the baseline: the 20x seal failure becomes a warning
    cfg = tmp_path / "envelope.toml"
    cfg.write_text("[envelope]\nleak_alarm_ratio = 30\n")
    rc, stdout, _ = cli("replay", *files, "--config", cfg, "--out", tmp_path / "new", "--diff", old)
    assert rc == 0
    table = json.loads((tmp_path / "new" / "archive-summary.json").read_text())
    assert [(c["recording"], c["actuator"]) for c in table["changed"]] == [("seal-failure.log.gz", "node1")]
    c = table["changed"][0]
    assert c["old"]["raised"] == {"leakage": "alarm"} and c["new"]["raised"] == {"leakage": "warning"}
    assert "seal-failure.log.gz node1: alarm (leakage alarm) -> warning (leakage warning)" in stdout


def test_expand_recordings_paths_directories_globs(archive_dir, tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    for d in ("a", "b"):
        shutil.copy(archive_dir / "nominal.log.gz", tmp_path / d / "nominal.log.gz")
    (tmp_path / "a" / "notes.txt").write_text("not a recording")
    got = ar.expand_recordings([str(tmp_path / "a"), str(tmp_path / "*" / "*.log.gz"),
                                str(tmp_path / "a" / "nominal.log.gz")])
    assert got == [tmp_path / "a" / "nominal.log.gz", tmp_path / "b" / "nominal.log.gz"]
    assert ar.recording_names(got) == ["a/nominal.log.gz", "b/nominal.log.gz"]
    jobs = ar.make_jobs(got, tmp_path / "out")
    assert [Path(j.events).name for j in jobs] == ["a__nominal.events.jsonl", "b__nominal.events.jsonl"]
    with pytest.raises(UserError, match="no recording matches"):
        ar.expand_recordings([str(tmp_path / "*.mf4")])
    (tmp_path / "empty").mkdir()
    with pytest.raises(UserError, match="no recording in this directory"):
        ar.expand_recordings([str(tmp_path / "empty")])


def test_a_missing_file_is_a_row_not_the_end(archive_dir, tmp_path):
    rc, stdout, err = cli("replay", archive_dir / "nominal.log.gz", tmp_path / "gone.log",
                          "--out", tmp_path / "out")
    assert rc == 3 and "gone.log: error" in stdout
    table = json.loads((tmp_path / "out" / "archive-summary.json").read_text())
    assert [f["status"] for f in table["files"]] == ["ok", "error"]
    assert "recording not found" in table["files"][1]["message"]


@pytest.mark.parametrize("argv, message", [
    (["--events", "e.jsonl"], "--events names one file"),
    (["--rrd", "x.rrd"], "--rrd names one file"),
    (["--workers", "0"], "--workers must be at least 1"),
    (["--dask", "tcp://nohost"], "expected tcp://HOST:PORT"),
    (["--diff", "missing-table.json"], "missing-table.json: archive summary not found"),
])
def test_bad_archive_options_are_one_line(archive_dir, tmp_path, argv, message):
    rc, _, err = cli("replay", archive_dir / "nominal.log.gz", archive_dir / "seal-failure.log.gz",
                     "--out", tmp_path / "out", *argv)
    assert rc == 2 and message in err and len(err.splitlines()) == 1, err


def test_diff_refuses_a_file_that_is_not_a_table(archive_dir, tmp_path):
    bad = tmp_path / "summary.json"
    bad.write_text(json.dumps({"frames": 1}))
    rc, _, err = cli("replay", archive_dir / "nominal.log.gz", "--diff", bad, "--out", tmp_path / "o")
    assert rc == 2 and "not an archive summary" in err


def test_an_unreachable_scheduler_is_one_line(archive_dir, tmp_path):
    import socket

    with socket.socket() as s:  # a loopback port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    rc, _, err = cli("replay", archive_dir / "nominal.log.gz", "--dask", f"tcp://127.0.0.1:{port}",
                     "--out", tmp_path / "out")
    assert rc == 2 and "cannot reach the scheduler" in err and len(err.splitlines()) == 1, err
