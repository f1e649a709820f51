"""Shared pieces of the speed-and-scale benchmarks (issue #5): the machine, cached recordings,
timed child processes with RSS/CPU sampling from /proc, medians, JSON results and tables.

Every benchmark writes ``benchmarks/results/<name>.json`` (``quick`` runs: ``<name>.quick.json``) with
the machine, the load average at each figure, the command that reproduces it, and a list of
``figures``: ``{name, target, measured, unit, reference, ratio, pass}``.
"""

from __future__ import annotations

import heapq
import json
import os
import platform
import signal
import statistics
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = Path(os.environ.get("HYDROTWIN_BENCH_RESULTS", ROOT / "benchmarks" / "results"))
PY = sys.executable
HYDROTWIN = [PY, "-m", "hydrotwin"]
CLK_TCK = os.sysconf("SC_CLK_TCK")
PAGE = os.sysconf("SC_PAGE_SIZE")
START_TIME = 1800000000  # fixed sample-0 time of every generated recording (reproducible files)


def cache_dir() -> Path:
    d = Path(os.environ.get("HYDROTWIN_BENCH_CACHE", "/tmp/hydrotwin-bench-cache"))
    d.mkdir(parents=True, exist_ok=True)
    return d


def machine() -> dict:
    model = platform.processor() or "?"
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=5).stdout
        for line in out.splitlines():
            if line.startswith("Model name:"):
                model = line.split(":", 1)[1].strip()
    except (OSError, subprocess.SubprocessError):
        pass
    return {"cpu": model, "cores": os.cpu_count(), "python": platform.python_version(),
            "kernel": platform.release()}


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def loadavg() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def median(xs) -> float:
    xs = [x for x in xs if x is not None]
    return float(statistics.median(xs)) if xs else float("nan")


# ------------------------------------------------------------------------- /proc sampling

def proc_cpu_s(pid: int) -> float:
    """utime + stime of ``pid`` (and its waited-for children) in seconds."""
    with open(f"/proc/{pid}/stat") as f:
        parts = f.read().rsplit(")", 1)[1].split()
    # fields after the comm: state=0 ... utime=11 stime=12 cutime=13 cstime=14
    return sum(int(parts[i]) for i in (11, 12, 13, 14)) / CLK_TCK


def proc_rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/statm") as f:
        return int(f.read().split()[1]) * PAGE / 2**20


@dataclass
class Run:
    cmd: list[str]
    rc: int
    wall_s: float
    cpu_s: float
    rss_mb: list[tuple[float, float]] = field(default_factory=list)  # (t since start, MB)
    stdout: str = ""
    stderr: str = ""

    @property
    def peak_rss_mb(self) -> float:
        return max((m for _, m in self.rss_mb), default=float("nan"))


class Child:
    """A child process whose CPU and RSS are sampled while it runs; its exact CPU time comes from
    ``wait4``'s rusage at the end, and its wall time from the moment a thread blocked in
    ``wait4`` reaps it (a poll between samples made every wall time a multiple of the sampling
    period: up to 1 s off). stdout/stderr go to temporary files (read back at the end)."""

    def __init__(self, cmd: list[str], env: dict | None = None, cwd: Path | None = None,
                 stdin=None) -> None:
        import tempfile

        self.cmd = [str(c) for c in cmd]
        e = dict(os.environ, RERUN_ANALYTICS="0", PYTHONUNBUFFERED="1")
        e.update(env or {})
        self._out = tempfile.TemporaryFile("w+")
        self._err = tempfile.TemporaryFile("w+")
        self.t0 = time.perf_counter()
        self.p = subprocess.Popen(self.cmd, stdout=self._out, stderr=self._err, env=e,
                                  cwd=str(cwd or ROOT), text=True, stdin=stdin)
        self.rss: list[tuple[float, float]] = []
        self.cpu_last = 0.0
        self.rc: int | None = None
        self.rusage_cpu: float | None = None
        self._ended = threading.Event()
        threading.Thread(target=self._reap, name=f"reap-{self.p.pid}", daemon=True).start()

    def _reap(self) -> None:
        # the only waiter: signals go through os.kill, never Popen's methods, which would poll
        # (and might reap) the child themselves
        try:
            _, status, ru = os.wait4(self.p.pid, 0)
        except ChildProcessError:  # reaped by someone else after all: no exit status, no accounting
            self.wall, self.rusage_cpu, self.rc = time.perf_counter() - self.t0, self.cpu_last, -1
        else:
            self.wall = time.perf_counter() - self.t0
            self.rusage_cpu = ru.ru_utime + ru.ru_stime
            self.p.returncode = os.waitstatus_to_exitcode(status)
            self.rc = self.p.returncode
        self._ended.set()

    @property
    def pid(self) -> int:
        return self.p.pid

    def sample(self) -> None:
        try:
            mb = proc_rss_mb(self.p.pid)
            if mb > 0:  # an ended child not yet reaped (a zombie) reads 0: not a sample
                self.rss.append((time.perf_counter() - self.t0, mb))
            self.cpu_last = proc_cpu_s(self.p.pid)
        except (OSError, ValueError, IndexError):
            pass

    def cpu_s(self) -> float:
        try:
            return proc_cpu_s(self.p.pid)
        except (OSError, ValueError, IndexError):
            return self.cpu_last

    def poll(self) -> int | None:
        return self.rc if self._ended.is_set() else None

    def stop(self, sig=signal.SIGTERM) -> None:
        if self.poll() is None:
            try:
                os.kill(self.p.pid, sig)
            except ProcessLookupError:  # it ended (and was reaped) since the poll
                pass

    def output(self) -> tuple[str, str]:
        self._out.seek(0)
        self._err.seek(0)
        return self._out.read(), self._err.read()

    def wait(self, timeout: float | None = None, every_s: float = 0.25) -> Run:
        deadline = None if timeout is None else time.perf_counter() + timeout
        while self.poll() is None:
            self.sample()
            if deadline is not None and time.perf_counter() > deadline:
                self.stop(signal.SIGKILL)
                deadline = None
            self._ended.wait(min(every_s, 0.02) if len(self.rss) < 5 else every_s)
        out, err = self.output()
        return Run(self.cmd, self.rc, self.wall, self.rusage_cpu, self.rss, out, err)


def run(cmd, timeout: float | None = None, every_s: float = 0.25, check: bool = True, **kw) -> Run:
    """Run ``cmd`` to the end, sampling CPU and RSS; raise on a non-zero exit when ``check``."""
    r = Child(cmd, **kw).wait(timeout, every_s)
    if check and r.rc != 0:
        raise RuntimeError(f"{' '.join(r.cmd)} exited {r.rc}: {r.stderr.strip()[-800:]}")
    return r


def timed(fn, *a, **kw) -> tuple[float, object]:
    t0 = time.perf_counter()
    out = fn(*a, **kw)
    return time.perf_counter() - t0, out


def growth(rss: list[tuple[float, float]], warmup_frac: float = 0.2) -> dict:
    """RSS after warm-up: first and last tenth of the rest, and the growth between them."""
    if len(rss) < 10:
        return {"samples": len(rss), "growth": float("nan")}
    t_end = rss[-1][0]
    rest = [m for t, m in rss if t >= warmup_frac * t_end]
    k = max(1, len(rest) // 10)
    first, last = median(rest[:k]), median(rest[-k:])
    return {"samples": len(rss), "after_warmup_mb": round(first, 1), "end_mb": round(last, 1),
            "peak_mb": round(max(m for _, m in rss), 1), "growth": round(last / first - 1.0, 4)}


# ------------------------------------------------------------------------- recordings

def bench_log(duration_s: float, node: int = 1, seed: int = 0, scenario: str = "nominal",
              truth: bool = False) -> Path:
    """A cached candump .log of ``hydrotwin bench --fast`` (and its truth CSV when asked)."""
    d = cache_dir()
    stem = f"{scenario}_{duration_s:g}s_node{node}_seed{seed}"
    path, tpath = d / f"{stem}.log", d / f"{stem}.truth.csv"
    done = d / f"{stem}.done"
    if done.exists() and path.exists() and (not truth or tpath.exists()):
        return path
    cmd = HYDROTWIN + ["bench", "--scenario", scenario, "--duration", f"{duration_s:g}", "--fast",
                       "--to", str(path), "--node", str(node), "--seed", str(seed),
                       "--start-time", str(START_TIME), "--overwrite", "--truth", str(tpath)]
    run(cmd, every_s=1.0)
    done.write_text(" ".join(cmd) + "\n")
    return path


def truth_path(log: Path) -> Path:
    return log.with_name(log.name[:-len(".log")] + ".truth.csv")


def merged_log(duration_s: float, nodes: int, scenario: str = "nominal") -> Path:
    """Several bench nodes (node n, seed n) merged by timestamp into one .log (cached)."""
    d = cache_dir()
    path = d / f"{scenario}_{duration_s:g}s_{nodes}nodes.log"
    done = path.with_suffix(".done")
    if done.exists() and path.exists():
        return path
    parts = [bench_log(duration_s, node=n, seed=n, scenario=scenario) for n in range(1, nodes + 1)]
    files = [open(p, "rb") for p in parts]
    try:
        with open(path, "wb") as out:
            # candump lines start with "(<seconds>.<micro>)": equal widths, so bytes sort as times
            out.writelines(heapq.merge(*files, key=lambda ln: ln[:ln.find(b")")]))
    finally:
        for f in files:
            f.close()
    done.write_text(f"merged {len(parts)} nodes\n")
    return path


# ------------------------------------------------------------------------- results

def figure(name: str, target: str, measured: float, unit: str, ok: bool | None,
           reference: float | None = None, ratio: float | None = None, **extra) -> dict:
    d = {"name": name, "target": target, "measured": _r(measured), "unit": unit,
         "reference": _r(reference), "ratio": _r(ratio), "pass": ok, "loadavg": loadavg()}
    d.update(extra)
    return d


def _r(x):
    if x is None or isinstance(x, (str, bool)):
        return x
    try:
        x = float(x)
    except (TypeError, ValueError):
        return x
    if x != x or x in (float("inf"), float("-inf")):
        return None
    return float(f"{x:.5g}")


def clean(obj):
    """NaN/inf -> None, numpy scalars -> Python, recursively (strict JSON)."""
    if isinstance(obj, dict):
        return {str(k): clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [clean(v) for v in obj]
    if hasattr(obj, "item") and not isinstance(obj, (str, bytes)):
        obj = obj.item()
    if isinstance(obj, float) and (obj != obj or obj in (float("inf"), float("-inf"))):
        return None
    return obj


def write_result(name: str, doc: dict, quick: bool) -> Path:
    RESULTS.mkdir(parents=True, exist_ok=True)
    doc = {"benchmark": name, "quick": quick, "machine": machine(),
           "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"), **doc}
    p = RESULTS / (f"{name}.quick.json" if quick else f"{name}.json")
    p.write_text(json.dumps(clean(doc), indent=1, allow_nan=False, default=_r) + "\n",
                 encoding="utf-8")
    return p


def publish(name: str, title: str, doc: dict, quick: bool) -> dict:
    """Write ``doc`` as the result ``name`` and print its figures under ``title``; returns it."""
    write_result(name, doc, quick)
    print_table(title, doc["figures"])
    return doc


def print_table(title: str, figures: list[dict], out=sys.stdout) -> None:
    print(f"\n{title}", file=out)
    head = f"{'figure':<44} {'target':<22} {'measured':>12} {'reference':>12} {'ratio':>8} {'pass':>5}  load"
    print(head, file=out)
    print("-" * len(head), file=out)
    for f in figures:
        def g(k):
            v = f.get(k)
            return "-" if v is None else (f"{v:.4g}" if isinstance(v, float) else str(v))
        ok = {True: "yes", False: "NO", None: "-"}[f.get("pass")]
        print(f"{f['name']:<44} {f['target']:<22} {g('measured'):>12} {g('reference'):>12} "
              f"{g('ratio'):>8} {ok:>5}  {f.get('loadavg', [''])[0]}", file=out)


def argparser(description: str):
    import argparse

    p = argparse.ArgumentParser(description=description)
    p.add_argument("--quick", action="store_true", help="CI-sized run (fewer, shorter runs)")
    return p
