"""The collector over a command's life (``hydrotwin.adapters.runtime.heap``): off while the
command starts, its start-up frozen once built, and everything as it was when ``main`` returns;
an archive run (many jobs in one process) never frozen."""

from __future__ import annotations

import gc
import json
from pathlib import Path

import pytest

from hydrotwin.adapters.cli.main import main
from hydrotwin.adapters.runtime import archive, heap

REPO = Path(__file__).resolve().parents[1]
NOMINAL = REPO / "recordings" / "nominal.log.gz"


@pytest.fixture(autouse=True)
def collector_restored():
    enabled = gc.isenabled()
    yield
    heap.release()
    assert gc.get_freeze_count() == 0, "a test left objects frozen"
    (gc.enable if enabled else gc.disable)()


def test_hold_settle_release():
    assert gc.isenabled() and gc.get_freeze_count() == 0
    heap.hold()
    assert not gc.isenabled()
    heap.hold()  # a second hold changes nothing
    keep = [object()]  # noqa: F841 - alive at settle
    heap.settle()
    assert gc.isenabled() and gc.get_freeze_count() > 0
    frozen = gc.get_freeze_count()
    heap.settle()  # once: a second settle freezes nothing more
    assert gc.get_freeze_count() == frozen
    heap.release()
    assert gc.isenabled() and gc.get_freeze_count() == 0
    heap.settle()  # not held: nothing to settle
    assert gc.get_freeze_count() == 0


def test_a_collector_off_before_hold_stays_off():
    gc.disable()
    heap.hold()
    heap.settle()
    assert not gc.isenabled() and gc.get_freeze_count() > 0
    heap.release()
    assert not gc.isenabled() and gc.get_freeze_count() == 0


def test_release_without_settle_gives_the_collector_back():
    heap.hold()
    heap.release()
    assert gc.isenabled() and gc.get_freeze_count() == 0


def _watch_settle(monkeypatch) -> list[tuple[bool, int]]:
    """Each settle's collector state just after it ran (enabled, objects frozen)."""
    seen: list[tuple[bool, int]] = []
    real = heap.settle

    def settle():
        real()
        seen.append((gc.isenabled(), gc.get_freeze_count()))

    monkeypatch.setattr(heap, "settle", settle)
    return seen


def test_replay_runs_on_its_frozen_start_up_and_gives_everything_back(tmp_path, monkeypatch):
    seen = _watch_settle(monkeypatch)
    out = tmp_path / "s.json"
    assert main(["replay", str(NOMINAL), "--fast", "--quiet", "--summary", str(out)]) == 0
    # settled once, before the first record: the imports (numpy, python-can, cantools, the
    # kernels) frozen by then, the collector on for the run
    assert len(seen) == 1 and seen[0][0] and seen[0][1] > 10_000
    assert gc.isenabled() and gc.get_freeze_count() == 0
    assert json.loads(out.read_text())["actuators"]


def test_an_archive_run_is_never_frozen(tmp_path, monkeypatch):
    seen = _watch_settle(monkeypatch)
    during: list[tuple[bool, int]] = []
    real = archive.replay_file

    def replay_file(*a, **kw):
        during.append((gc.isenabled(), gc.get_freeze_count()))
        return real(*a, **kw)

    monkeypatch.setattr(archive, "replay_file", replay_file)
    rc = main(["replay", str(NOMINAL), str(REPO / "recordings" / "pump-wear.log.gz"),
               "--out", str(tmp_path / "out"), "--quiet"])
    assert rc == 0 and not seen
    assert during == [(True, 0), (True, 0)]  # each job with the usual collector


def test_serve_settles_once_built(monkeypatch):
    seen = _watch_settle(monkeypatch)
    assert main(["serve", "--from", "can:virtual:heap-test", "--duration", "0.5", "--quiet"]) == 0
    assert len(seen) == 1 and seen[0][0] and seen[0][1] > 10_000
    assert gc.isenabled() and gc.get_freeze_count() == 0


def test_a_command_that_does_not_settle_runs_with_the_usual_collector(tmp_path, monkeypatch):
    from hydrotwin.adapters.cli.commands import report_cmd

    during: list[bool] = []
    real = report_cmd.run

    def run(args):
        during.append(gc.isenabled())
        return real(args)

    monkeypatch.setattr(report_cmd, "run", run)
    assert main(["report"]) == 0
    assert during == [True] and gc.get_freeze_count() == 0
