"""Re-judging an archive: many recordings replayed in parallel, one summary table.

A fleet's recordings are re-judged when a calibration changes ("what would have alarmed?").
Every recording is replayed by ``replay_file`` -- the same function ``hydrotwin replay FILE``
runs -- so its events and summary are those of replaying it alone. The jobs run in this
process, on a Dask ``LocalCluster`` (worker processes on loopback, dashboard off) or on an
existing Dask cluster; each job returns its rows of the table (per recording and actuator:
status, verdict, alarms, cycle verdicts, estimates). A damaged file, a file that cannot be
read and a worker that dies are rows of the table with their status; the others complete.

Dask is imported only when a cluster is used (``pip install 'hydrotwin[fleet]'``).
"""

from __future__ import annotations

import glob
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Callable, Iterable

from hydrotwin.adapters.address import FILE_FORMATS, file_format
from hydrotwin.adapters.errors import UserError

TABLE_FORMAT = "hydrotwin-archive-summary"
SEVERITY_RANK = {"ok": 0, "warning": 1, "alarm": 2}
# the estimates that go into the table (summary keys, already rounded to 6 digits there)
ESTIMATE_KEYS = ("leak_coeff_40c", "baseline_leak_coeff_40c", "payload_kg", "eta_v", "eta_m",
                 "eta_o", "flow_gain")


# ---------------------------------------------------------------- one recording

def replay_file(path: str | Path, *, config: str | None = None, baseline: str | None = None,
                nodes: list[int] | None = None, events: str | None = None,
                rrd: str | None = None, summary: str | None = None,
                save_baseline: str | None = None, speed: float | None = None,
                progress: bool | None = False, overwrite: bool = False,
                observe: Iterable = (), kernels: str | None = None,
                ready: Callable[[], None] | None = None) -> tuple[dict, list]:
    """Replay one recording through the twin and its file sinks: (summary, damage).

    ``speed`` None is as fast as possible; ``observe`` are extra sinks (the archive's verdict
    tally); ``kernels`` the EKF's (``twin.ekf_kernels``; None: the config's); ``ready`` is
    called once the twin, the source and the sinks are built, before the first record (the
    CLI's ``heap.settle``). The summary is written to ``summary`` if given. Raises
    ``UserError`` for a file that cannot be read at all; damage is returned, not raised.
    """
    from hydrotwin.adapters.cli.twin_options import build_file_sinks, build_twin, write_baseline
    from hydrotwin.adapters.runtime.pipeline import Pacer, Pipeline, Progress, write_json
    from hydrotwin.adapters.runtime.replay_source import ReplaySource

    # the namespace build_twin checks (node range, the outputs under the overwrite policy)
    args = SimpleNamespace(config=config, baseline=baseline, events=events, rrd=rrd,
                           summary=summary, save_baseline=save_baseline, node=nodes,
                           overwrite=overwrite, kernels=kernels)
    twin = build_twin(args)
    src = ReplaySource(path, nodes, config=config, twin=twin)
    pipe = Pipeline(twin, build_file_sinks(args, twin, source=str(path), replay=True) + list(observe))
    pacer = Pacer(speed)
    bar = None
    if ready is not None:
        ready()
    try:
        for t_rec, cols in src:
            if bar is None:
                bar = Progress(src.span_s, "replay", progress)
                t_start = t_rec
            pacer.wait(t_rec)
            pipe.push(cols)
            bar.update(t_rec - t_start)
    except KeyboardInterrupt:
        pass
    finally:
        pipe.finish()
        if bar is not None:
            bar.close()
    pipe.stats.damage = list(src.damage)
    result = pipe.summary(src.rejects, src.frames)
    if summary:
        write_json(summary, result)
    if save_baseline:
        write_baseline(save_baseline, twin)
    return result, list(src.damage)


class VerdictTally:
    """A sink that keeps, per actuator, the worst severity raised for each kind of event."""

    def __init__(self) -> None:
        self.raised: dict[str, dict[str, str]] = {}

    def handle(self, outputs) -> None:
        for o in outputs:
            for ev in o.events:
                self._note(ev)

    def handle_events(self, events) -> None:
        for ev in events:
            self._note(ev)

    def _note(self, ev) -> None:
        if ev.state != "raised" or ev.severity not in ("warning", "alarm"):
            return  # cycle verdicts (passed/warning/alarm) are counted in the summary's "cycles"
        kinds = self.raised.setdefault(ev.actuator, {})
        if SEVERITY_RANK[ev.severity] > SEVERITY_RANK.get(kinds.get(ev.kind, "ok"), 0):
            kinds[ev.kind] = ev.severity

    def close(self) -> None:
        pass


# ---------------------------------------------------------------- jobs

@dataclass(frozen=True)
class ReplayJob:
    """One recording of an archive and where its events and summary go."""

    recording: str  # its name in the table
    path: str  # absolute, so a worker in another directory finds it
    events: str
    summary: str
    config: str | None = None
    baseline: str | None = None
    nodes: tuple[int, ...] | None = None
    overwrite: bool = False
    kernels: str | None = None


def run_job(job: ReplayJob) -> dict:
    """Replay one job and return its entry of the table (runs in a worker; never raises for
    a bad recording: the failure is the entry's status)."""
    from hydrotwin.adapters.recording_base import damage_summary

    t0, c0 = time.monotonic(), time.process_time()
    tally = VerdictTally()
    try:
        summary, damage = replay_file(job.path, config=job.config, baseline=job.baseline,
                                      nodes=list(job.nodes) if job.nodes else None,
                                      events=job.events, summary=job.summary,
                                      overwrite=job.overwrite, observe=[tally],
                                      kernels=job.kernels)
    except UserError as exc:
        return failed_entry(job, "error", str(exc), time.monotonic() - t0)
    except Exception as exc:  # one broken file must not stop the archive
        return failed_entry(job, "error", f"{type(exc).__name__}: {exc}", time.monotonic() - t0)
    status = "damaged" if damage else "ok"
    message = f"{damage_summary(damage)} (the rest was processed)" if damage else ""
    return {"recording": job.recording, "path": job.path, "status": status, "message": message,
            "events": job.events, "summary": job.summary,
            "frames": summary["frames"], "samples": summary["samples"],
            "sim_time_s": summary["sim_time_s"], "wall_s": round(time.monotonic() - t0, 3),
            "cpu_s": round(time.process_time() - c0, 3), "rejected": summary["rejected"],
            "actuators": {name: actuator_row(a, tally.raised.get(name, {}))
                          for name, a in summary["actuators"].items()}}


def failed_entry(job: ReplayJob, status: str, message: str, wall_s: float = math.nan) -> dict:
    return {"recording": job.recording, "path": job.path, "status": status, "message": message,
            "events": job.events, "summary": job.summary, "frames": 0, "samples": 0,
            "sim_time_s": 0.0, "wall_s": None if math.isnan(wall_s) else round(wall_s, 3),
            "cpu_s": None, "rejected": {}, "actuators": {}}


def actuator_row(a: dict, raised: dict[str, str]) -> dict:
    """One actuator's row: its verdict (worst severity raised), alarms and estimates."""
    worst = max((SEVERITY_RANK[s] for s in raised.values()), default=0)
    row = {"verdict": next(k for k, v in SEVERITY_RANK.items() if v == worst),
           "raised": {k: raised[k] for k in sorted(raised)},
           "alarms": a.get("alarms", {}), "warnings": a.get("warnings", {})}
    c = a.get("cycles")
    if c:
        row["cycles"] = {k: c.get(k, 0) for k in ("passed", "warning", "alarm", "undetermined")}
    for k in ESTIMATE_KEYS:
        row[k] = a.get(k)
    return row


# ---------------------------------------------------------------- choosing the recordings

def is_recording(path: Path) -> bool:
    return path.is_file() and file_format(path.name) is not None


def expand_recordings(specs: list[str]) -> list[Path]:
    """Paths, directories (their recordings, sorted) and globs, in the order given, each once."""
    out: list[Path] = []
    seen: set[Path] = set()

    def add(p: Path) -> None:
        key = p.resolve()
        if key not in seen:
            seen.add(key)
            out.append(p)

    for spec in specs:
        p = Path(spec)
        if p.is_dir():
            found = sorted(q for q in p.iterdir() if is_recording(q))
            if not found:
                known = ", ".join(FILE_FORMATS)
                raise UserError(f"{spec}: no recording in this directory (suffixes {known})")
            for q in found:
                add(q)
        elif glob.has_magic(spec):
            found = sorted(Path(q) for q in glob.glob(spec, recursive=True) if is_recording(Path(q)))
            if not found:
                raise UserError(f"{spec}: no recording matches")
            for q in found:
                add(q)
        else:
            add(p)  # a missing or unreadable file is a row of the table, not the end
    return out


def strip_suffix(name: str) -> str:
    lower = name.lower()
    for suffix in FILE_FORMATS:  # ".log.gz" before ".log"
        if lower.endswith(suffix) and len(lower) > len(suffix):
            return name[: -len(suffix)]
    return name


def recording_names(paths: list[Path]) -> list[str]:
    """Short unique names: the file name, or its path below the common parent if two files
    share a name."""
    names = [p.name for p in paths]
    if len(set(names)) == len(names):
        return names
    absolute = [p.resolve() for p in paths]
    common = Path(os.path.commonpath([str(a.parent) for a in absolute]))
    return [a.relative_to(common).as_posix() for a in absolute]


def make_jobs(paths: list[Path], out_dir: Path, config: str | None = None,
              baseline: str | None = None, nodes: list[int] | None = None,
              overwrite: bool = False, kernels: str | None = None) -> list[ReplayJob]:
    names = recording_names(paths)
    jobs = []
    for p, name in zip(paths, names):
        stem = strip_suffix(name).replace("/", "__")
        jobs.append(ReplayJob(recording=name, path=str(p.resolve()),
                              events=str((out_dir / f"{stem}.events.jsonl").resolve()),
                              summary=str((out_dir / f"{stem}.summary.json").resolve()),
                              config=str(Path(config).resolve()) if config else None,
                              baseline=str(Path(baseline).resolve()) if baseline else None,
                              nodes=tuple(nodes) if nodes else None, overwrite=overwrite,
                              kernels=kernels))
    return jobs


# ---------------------------------------------------------------- engines

@dataclass
class ArchiveRun:
    entries: list[dict]
    engine: str
    workers: int
    wall_s: float
    jobs_wall_s: float  # from the first submission to the last result (no cluster start-up)
    extra: dict = field(default_factory=dict)


def run_serial(jobs: list[ReplayJob], task: Callable = run_job, on_done=None) -> list[dict]:
    out = []
    for j in jobs:
        e = task(j)
        out.append(e)
        if on_done:
            on_done(e)
    return out


def check_scheduler_address(address: str) -> str:
    if "://" not in address:
        address = "tcp://" + address
    scheme, _, rest = address.partition("://")
    host, _, port = rest.rpartition(":")
    if scheme not in ("tcp", "tls") or not host or not port.isdigit():
        raise UserError(f"--dask {address!r}: expected tcp://HOST:PORT (e.g. tcp://10.0.0.5:8786)")
    return address


def import_distributed():
    try:
        import distributed  # noqa: F401
    except ModuleNotFoundError:
        raise UserError("--workers/--dask need Dask: pip install 'hydrotwin[fleet]'") from None
    return distributed


def local_cluster(workers: int):
    """A Dask LocalCluster of ``workers`` single-threaded processes on loopback, no dashboard.

    A task whose worker dies is failed at once (allowed-failures 0: a recording that kills its
    worker would kill the next one too); ``run_dask`` keeps one task per worker in flight, so
    a death takes only the recording that was running with it.
    """
    distributed = import_distributed()
    return distributed.LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                    host="127.0.0.1", dashboard_address=None, protocol="tcp",
                                    scheduler_kwargs={"allowed_failures": 0},
                                    silence_logs=40)  # errors only


def run_dask(jobs: list[ReplayJob], client, task: Callable = run_job,
             on_done=None) -> tuple[list[dict], float]:
    """Every job as one Dask task; a task that fails (a worker that died: KilledWorker) is
    the job's entry with status ``worker died`` (or ``error``). Returns entries in job order
    and the wall time from submission to the last result.

    At most one task per worker thread is in flight: the scheduler would otherwise hand a
    worker several of a small batch at once, and a worker that dies fails every task it holds.
    """
    from distributed import as_completed
    from distributed.scheduler import KilledWorker

    info = client.scheduler_info()
    window = max(1, sum(w.get("nthreads", 1) for w in info.get("workers", {}).values()))
    t0 = time.monotonic()
    entries: list[dict | None] = [None] * len(jobs)
    index: dict = {}
    pending = iter(enumerate(jobs))

    def submit_next(queue) -> None:
        nxt = next(pending, None)
        if nxt is not None:
            i, j = nxt
            fut = client.submit(task, j, key=f"hydrotwin-replay-{i}", pure=False)
            index[fut.key] = i
            queue.add(fut)

    queue = as_completed([])
    for _ in range(window):
        submit_next(queue)
    for fut in queue:
        i = index[fut.key]
        try:
            e = fut.result()
        except KilledWorker as exc:
            e = failed_entry(jobs[i], "worker died",
                             f"the worker running it died ({exc.__class__.__name__})")
        except Exception as exc:
            e = failed_entry(jobs[i], "error", f"{type(exc).__name__}: {exc}")
        entries[i] = e
        fut.release()
        if on_done:
            on_done(e)
        submit_next(queue)
    return entries, time.monotonic() - t0  # type: ignore[return-value]


def warm_up(config: str | None = None, kernels: str | None = None) -> None:
    """Import what a job needs (numpy, the twin, the readers, the Rerun-free sinks) and load
    the EKF kernels its jobs use (numba's import and its cache's load are about 0.9 s a
    process: paid by every worker at once, not in each one's first job). A choice that cannot
    load is left to the jobs, which report it."""
    import hydrotwin.adapters.runtime.replay_source  # noqa: F401
    from hydrotwin.adapters.cli.twin_options import twin_config
    from hydrotwin.twin.params import ConfigError

    try:
        twin_config(SimpleNamespace(config=config, kernels=kernels))
    except (UserError, ConfigError):
        pass


def run_archive(jobs: list[ReplayJob], workers: int | None = None, scheduler: str | None = None,
                task: Callable = run_job, on_done=None) -> ArchiveRun:
    """Run the jobs: on the Dask scheduler at ``scheduler``, on a LocalCluster of ``workers``
    processes, or here one after the other (neither given)."""
    t0 = time.monotonic()
    if scheduler is None and not workers:
        entries = run_serial(jobs, task, on_done)
        wall = time.monotonic() - t0
        return ArchiveRun(entries, "serial", 1, wall, wall)
    distributed = import_distributed()
    if scheduler is not None:
        address = check_scheduler_address(scheduler)
        try:
            client = distributed.Client(address, timeout=10)
        except (OSError, TimeoutError) as exc:
            raise UserError(f"--dask {address}: cannot reach the scheduler: {exc}") from None
        with client:
            n = len(client.scheduler_info().get("workers", {}))
            entries, jobs_wall = run_dask(jobs, client, task, on_done)
        return ArchiveRun(entries, f"dask {address}", n, time.monotonic() - t0, jobs_wall)
    cluster = local_cluster(workers)
    try:
        with distributed.Client(cluster) as client:
            client.wait_for_workers(workers, timeout=60)
            # imports in every worker at once, not in each one's first job
            client.run(warm_up, jobs[0].config if jobs else None,
                       jobs[0].kernels if jobs else None)
            startup = time.monotonic() - t0
            entries, jobs_wall = run_dask(jobs, client, task, on_done)
    finally:
        cluster.close()
    return ArchiveRun(entries, "dask LocalCluster", workers, time.monotonic() - t0, jobs_wall,
                      {"startup_s": round(startup, 3)})


# ---------------------------------------------------------------- the table

def table(run: ArchiveRun) -> dict:
    """The summary table: recordings with their status, and one row per recording and actuator."""
    rows = []
    for e in run.entries:
        if not e["actuators"]:
            rows.append({"recording": e["recording"], "actuator": None, "status": e["status"],
                         "verdict": None})
        for name, a in e["actuators"].items():
            rows.append({"recording": e["recording"], "actuator": name, "status": e["status"], **a})
    failed = sum(e["status"] != "ok" for e in run.entries)
    return {"format": TABLE_FORMAT, "version": 1, "engine": run.engine, "workers": run.workers,
            "wall_s": round(run.wall_s, 3), "jobs_wall_s": round(run.jobs_wall_s, 3),
            "recordings": len(run.entries), "not_ok": failed,
            "files": [{k: e.get(k) for k in ("recording", "status", "message", "frames", "samples",
                                              "sim_time_s", "wall_s", "cpu_s", "events", "summary",
                                              "rejected")}
                      for e in run.entries],
            "rows": rows}


def read_table(path: str) -> dict:
    from hydrotwin.adapters.config_files import read_text

    try:
        doc = json.loads(read_text(path, "archive summary"))
    except json.JSONDecodeError as exc:
        raise UserError(f"{path}: invalid JSON at line {exc.lineno}: {exc.msg}") from None
    if not isinstance(doc, dict) or doc.get("format") != TABLE_FORMAT or not isinstance(doc.get("rows"), list):
        raise UserError(f"{path}: not an archive summary (format {TABLE_FORMAT!r} with rows)")
    return doc


def _judgement(row: dict | None) -> dict | None:
    """What --diff compares: status, verdict, the alarms raised and the cycle verdicts."""
    if row is None:
        return None
    return {"status": row.get("status"), "verdict": row.get("verdict"),
            "raised": row.get("raised") or {}, "cycles": row.get("cycles")}


def diff_tables(old: dict, new: dict) -> list[dict]:
    """Rows whose judgement changed, appeared or disappeared, keyed by recording and actuator."""
    def index(doc):
        return {(r.get("recording"), r.get("actuator")): r for r in doc["rows"]}

    o, n = index(old), index(new)
    changes = []
    for key in sorted(set(o) | set(n), key=lambda k: (str(k[0]), str(k[1]))):
        a, b = _judgement(o.get(key)), _judgement(n.get(key))
        if a == b:
            continue
        changes.append({"recording": key[0], "actuator": key[1], "old": a, "new": b})
    return changes


def describe(j: dict | None) -> str:
    if j is None:
        return "absent"
    if j["status"] not in ("ok", "damaged") or j["verdict"] is None:
        return str(j["status"])
    raised = ", ".join(f"{k} {v}" for k, v in j["raised"].items())
    s = j["verdict"] + (f" ({raised})" if raised else "")
    c = j.get("cycles")
    if c:
        s += (f", cycles {c['passed']} passed/{c['warning']} warning/{c['alarm']} alarm/"
              f"{c['undetermined']} undetermined")
    if j["status"] == "damaged":
        s += " [damaged file]"
    return s


def print_table(doc: dict, out=None) -> None:
    out = out or sys.stdout
    print(f"{doc['recordings']} recordings on {doc['engine']} ({doc['workers']} workers) "
          f"in {doc['wall_s']:.1f} s; {doc['not_ok']} not ok", file=out)
    head = (f"{'recording':<28} {'actuator':<12} {'status':<11} {'verdict':<8} "
            f"{'C_t40/base':>10} {'payload kg':>10} {'eta_v':>6} {'eta_m':>6} {'eta_o':>6}  raised")
    print(head, file=out)

    def g(r, k, fmt):
        v = r.get(k)
        return format(v, fmt) if isinstance(v, (int, float)) else "-"

    for r in doc["rows"]:
        ct, base = r.get("leak_coeff_40c"), r.get("baseline_leak_coeff_40c")
        ratio = f"{ct / base:.1f}" if ct and base else "-"
        raised = ", ".join(f"{k} {v}" for k, v in (r.get("raised") or {}).items()) or "-"
        print(f"{r['recording']:<28} {str(r['actuator'] or '-'):<12} {r['status']:<11} "
              f"{str(r.get('verdict') or '-'):<8} {ratio:>10} {g(r, 'payload_kg', '>10.1f')} "
              f"{g(r, 'eta_v', '>6.3f')} {g(r, 'eta_m', '>6.3f')} {g(r, 'eta_o', '>6.3f')}  {raised}",
              file=out)
    for f in doc["files"]:
        if f["status"] != "ok":
            print(f"{f['recording']}: {f['status']}: {f['message']}", file=out)


def print_diff(changes: list[dict], old_path: str, out=None) -> None:
    out = out or sys.stdout
    if not changes:
        print(f"no verdict changed against {old_path}", file=out)
        return
    print(f"{len(changes)} verdicts changed against {old_path}:", file=out)
    for c in changes:
        print(f"  {c['recording']} {c['actuator'] or '-'}: {describe(c['old'])} -> "
              f"{describe(c['new'])}", file=out)
