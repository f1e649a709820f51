"""A newcomer's first hour (issue 11): what a new user meets, through the real CLI.

No machine path in the tests; Zenoh --wait-subscriber really waits (real sessions on loopback)
and bench/play say how many messages a subscriber could have seen; .mf4 needs the mf4 extra,
said in one line before any file exists; serve says what it does; one overwrite policy; clean
one-line errors; --version.
"""

from __future__ import annotations

import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from hydrotwin.adapters.cli.main import main
from hydrotwin.adapters.zenoh.session import SessionOptions, open_session, release
from hydrotwin.adapters.zenoh.telemetry import ZenohTelemetryPublisher
from zenoh_util import free_port, wait_until

ROOT = Path(__file__).resolve().parents[1]
HYDROTWIN = [sys.executable, "-m", "hydrotwin"]
START = 1.8e9


def cli(*argv, timeout=120, cwd=None):
    return subprocess.run(HYDROTWIN + [str(a) for a in argv], cwd=cwd or ROOT,
                          capture_output=True, text=True, timeout=timeout)


def one_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


# ------------------------------------------------------------------ 1. no machine path

# absolute paths of one machine: /work, /root, /home, or a literal /tmp path (tmp_path is fine)
MACHINE_PATH = re.compile(r"""["'\s(=](/work/|/root/|/home/|/tmp/)""")


def test_no_test_names_a_path_of_one_machine():
    bad = []
    for p in sorted((ROOT / "tests").rglob("*")):
        if p.suffix not in (".py", ".md", ".sh", ".toml") or p.name == Path(__file__).name:
            continue
        for i, line in enumerate(p.read_text(encoding="utf-8", errors="replace").splitlines(), 1):
            if MACHINE_PATH.search(line) and "case \"$PWD/\"" not in line:
                bad.append(f"{p.relative_to(ROOT)}:{i}: {line.strip()}")
    assert not bad, "\n".join(bad)


def test_version():
    from importlib.metadata import version

    r = cli("--version")
    assert r.returncode == 0 and r.stdout.strip() == f"hydrotwin {version('hydrotwin')}"


# ------------------------------------------------------------------ 2. one config file

def test_a_section_is_one_registry_entry(monkeypatch, tmp_path):
    """A section read outside the twin is one entry (None) in twin.config.SECTIONS: then every
    command accepts it and its reader gets the table; before that entry it is refused."""
    from hydrotwin.adapters.config_files import load_config, load_section
    from hydrotwin.twin import config as tc
    from hydrotwin.twin.params import ConfigError

    cfg = tmp_path / "c.toml"
    cfg.write_text("[cylinder]\nbore_mm = 60\n[plugin]\nmode = 'x'\n")
    with pytest.raises(ConfigError, match=r"c.toml: \[plugin\]: unknown section \(known: cylinder, "):
        load_config(cfg)
    monkeypatch.setitem(tc.SECTIONS, "plugin", None)
    params, _ = load_config(cfg)
    assert abs(params.cylinder.bore_m - 0.06) < 1e-12
    assert load_section(cfg, "plugin") == {"mode": "x"} and load_section(cfg, "twin") == {}
    cfg.write_text("plugin = 3\n")
    with pytest.raises(ConfigError, match="plugin: expected a table"):
        load_config(cfg)


# ------------------------------------------------------------------ 3. no silent loss on Zenoh

def test_wait_matching_sees_a_real_subscriber_come_and_go():
    """MatchingStatus is an object (always truthy): the sink must read its .matching."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    key = "hydraulics/nc/arm/telemetry"
    listener = open_session(SessionOptions(listen=(ep,)))
    sink = ZenohTelemetryPublisher(SessionOptions(mode="client", connect=(ep,)))
    try:
        t = time.monotonic()
        assert sink.wait_matching(key=key, timeout_s=0.3) is False
        assert time.monotonic() - t >= 0.3  # it waited the time it was given
        sink.put_raw(key, b"{}")
        sub = listener.declare_subscriber("hydraulics/**", lambda _s: None)
        assert sink.wait_matching(key=key, timeout_s=10)
        assert wait_until(lambda: sink._matching.get(key), 10)  # the listener saw it
        sink.put_raw(key, b"{}")
        sub.undeclare()
        assert wait_until(lambda: not sink.matching(key), 10)
        assert wait_until(lambda: not sink._matching.get(key), 10)
        sink.put_raw(key, b"{}")
        assert (sink.sent_messages, sink.matched_messages) == (3, 1)
        assert sink.delivery_line() == ("1 of 3 messages put while a subscriber matched "
                                        "(2 put with none: nobody could see them)")
    finally:
        sink.close()
        release(session=listener)


def test_bench_to_zenoh_without_subscriber_says_so_and_fails():
    ep = f"tcp/127.0.0.1:{free_port()}"
    t = time.monotonic()
    r = cli("bench", "--to", "zenoh:hydraulics/nc/none/telemetry", "--duration", "0.5", "--fast",
            "--wait-subscriber", "1", "--zenoh-listen", ep)
    assert time.monotonic() - t >= 1.0
    line = one_line(r.stderr)
    assert r.returncode == 2
    assert "no subscriber on hydraulics/nc/none/telemetry within 1 s" in line and "--publish-anyway" in line


def test_bench_publish_anyway_reports_what_nobody_saw():
    ep = f"tcp/127.0.0.1:{free_port()}"
    r = cli("bench", "--to", "zenoh:hydraulics/nc/none/telemetry", "--duration", "0.2", "--fast",
            "--wait-subscriber", "0.3", "--publish-anyway", "--zenoh-listen", ep)
    assert r.returncode == 0, r.stderr
    assert "no subscriber on hydraulics/nc/none/telemetry within 0.3 s; publishing anyway" in r.stderr
    assert "bench: 0 of 200 messages put while a subscriber matched (200 put with none" in r.stderr


def test_bench_and_play_with_a_real_subscriber_count_every_message(tmp_path):
    ep = f"tcp/127.0.0.1:{free_port()}"
    got: list[bytes] = []
    listener = open_session(SessionOptions(listen=(ep,)))
    sub = listener.declare_subscriber("hydraulics/**", lambda s: got.append(bytes(s.payload)))
    client = ["--zenoh-mode", "client", "--zenoh-connect", ep, "--wait-subscriber", "20"]
    try:
        rec = tmp_path / "sent.jsonl"
        r = cli("bench", "--to", "zenoh:hydraulics/nc/arm/telemetry", "--duration", "0.3", "--fast",
                "--start-time", START, "--record", rec, *client)
        assert r.returncode == 0, r.stderr
        assert "bench: 300 of 300 messages put while a subscriber matched" in r.stderr
        assert wait_until(lambda: len(got) >= 300, 10) and len(got) == 300
        r = cli("play", rec, "--to", "zenoh:hydraulics/**", "--fast", *client)
        assert r.returncode == 0, r.stderr
        assert "play: 300 of 300 messages put while a subscriber matched" in r.stderr
        assert wait_until(lambda: len(got) >= 600, 10) and len(got) == 600
    finally:
        sub.undeclare()
        release(session=listener)


def test_play_to_zenoh_without_subscriber_fails_in_one_line(tmp_path):
    rec = tmp_path / "r.jsonl"
    assert main(["bench", "--to", str(rec), "--fast", "--duration", "0.05",
                 "--start-time", str(START), "--actuator", "nc/arm"]) == 0
    r = cli("play", rec, "--to", "zenoh:hydraulics/**", "--fast", "--wait-subscriber", "0.3",
            "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}")
    assert r.returncode == 2 and "no subscriber on hydraulics/nc/arm/telemetry" in one_line(r.stderr)


# ------------------------------------------------------------------ 4. .mf4 is an extra

NO_ASAMMDF = ("import sys; sys.modules['asammdf'] = None\n"
              "from hydrotwin.adapters.cli.main import main\nsys.exit(main(sys.argv[1:]))")


@pytest.mark.parametrize("argv", [
    ["bench", "--to", "{d}/x.mf4", "--fast", "--duration", "0.1"],
    ["bench", "--to", "{d}/x.log", "--record", "{d}/x.mf4", "--fast", "--duration", "0.1"],
    ["record", "--from", "can:virtual:nc-mf4", "--out", "{d}/x.mf4", "--duration", "0.1"],
    ["serve", "--from", "can:virtual:nc-mf4", "--record", "{d}/x.mf4", "--duration", "0.1"],
])
def test_mf4_without_asammdf_names_the_extra_and_creates_nothing(argv, tmp_path):
    r = subprocess.run([sys.executable, "-c", NO_ASAMMDF] + [a.format(d=tmp_path) for a in argv],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    line = one_line(r.stderr)
    assert "x.mf4: writing .mf4 needs asammdf: pip install 'hydrotwin[mf4]'" in line
    assert list(tmp_path.iterdir()) == []  # checked before any file was created


def test_reading_mf4_without_asammdf_names_the_extra(tmp_path):
    p = tmp_path / "r.mf4"
    assert main(["bench", "--to", str(p), "--fast", "--duration", "0.1"]) == 0
    r = subprocess.run([sys.executable, "-c", NO_ASAMMDF, "play", str(p), "--to", "can:virtual:nc"],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "reading .mf4 needs asammdf: pip install 'hydrotwin[mf4]'" in one_line(r.stderr)


# ------------------------------------------------------------------ 5. serve says what it does

def test_serve_says_what_it_listens_on_sees_and_wrote(tmp_path, capsys):
    log = tmp_path / "b.log"
    assert main(["bench", "--to", str(log), "--fast", "--duration", "1", "--node", "3",
                 "--start-time", str(START)]) == 0
    import can

    frames = list(can.LogReader(str(log)))
    chan = f"nc-serve-{time.monotonic_ns()}"

    def feed():
        time.sleep(1.0)
        bus = can.Bus(interface="virtual", channel=chan)
        try:
            for m in frames:
                bus.send(m)
        finally:
            bus.shutdown()

    th = threading.Thread(target=feed, daemon=True)
    th.start()
    capsys.readouterr()
    ev, summ = tmp_path / "e.jsonl", tmp_path / "s.json"
    rc = main(["serve", "--from", f"can:virtual:{chan}", "--to", "zenoh:hydraulics/**",
               "--zenoh-listen", f"tcp/127.0.0.1:{free_port()}", "--events", str(ev),
               "--summary", str(summ), "--duration", "3"])
    th.join(5)
    out = capsys.readouterr()
    assert rc == 0, out.err
    err = out.err
    assert f"listening on can:virtual:{chan} (python-can virtual, channel {chan})" in err
    assert "Zenoh session: peer, listen tcp/127.0.0.1:" in err
    assert "publishing hydraulics/<machine>/<actuator>/twin/state" in err
    assert err.index("waiting for telemetry") < err.index("first telemetry from node3 (can)")
    assert "first telemetry from node3 (can); its state on hydraulics/bench/node3/twin/state" in err
    assert err.count("first telemetry from") == 1
    assert f"wrote: events {ev}; summary {summ}" in out.out and ev.exists()
    # the input fell silent after 1 s of data: stale is raised live, printed, and counted
    import json

    stale = [e for e in map(json.loads, ev.read_text().splitlines())
             if e["kind"] == "stale" and e["state"] == "raised"]
    assert len(stale) == 1 and stale[0]["severity"] == "warning"
    a = json.loads(summ.read_text())["actuators"]["node3"]
    assert a["warnings"].get("stale") == 1 and "stale" not in a["alarms"]
    assert "node3: WARNING stale raised at +" in err


def test_serve_quiet_says_nothing(tmp_path):
    r = cli("serve", "--from", "can:virtual:nc-q", "--duration", "0.2", "--quiet")
    assert r.returncode == 0 and r.stderr == "" and r.stdout == "", r.stderr


def test_serve_help_marks_repeatable_options_and_quiet():
    r = cli("serve", "--help")
    text = " ".join(r.stdout.split())
    assert re.search(r"--to ADDRESS where TWIN_STATE [^-]*\(repeatable\)", text), text
    assert re.search(r"--from ADDRESS can:[^-]* \(repeatable\) --to", text), text
    assert re.search(r"--quiet\s+no start-up lines", text)


# ------------------------------------------------------------------ 6. output that says what happened

def test_replay_counts_sensor_fault_warnings_apart_and_says_how_to_open_the_dashboard(tmp_path, capsys):
    """A p_cyl dropout at 15-17 s is a sensor_fault *warning*: counted under warnings, not
    alarms, and printed with its time since the start; replay --rrd names the viewer command."""
    import json

    log, rrd, ev, summ = (tmp_path / n for n in ("sf.log", "sf.rrd", "sf.jsonl", "sf.json"))
    assert main(["bench", "--scenario", "sensor-faults", "--to", str(log), "--fast", "--duration", "20",
                 "--start-time", str(START)]) == 0
    capsys.readouterr()
    assert main(["replay", str(log), "--fast", "--rrd", str(rrd), "--events", str(ev),
                 "--summary", str(summ)]) == 0
    out = capsys.readouterr().out
    a = json.loads(summ.read_text())["actuators"]["node1"]
    assert a["warnings"].get("sensor_fault", 0) >= 1 and "sensor_fault" not in a["alarms"]
    events = [json.loads(ln) for ln in ev.read_text().splitlines()]
    sf = next(e for e in events if e["kind"] == "sensor_fault" and e["state"] == "raised")
    assert sf["severity"] == "warning" and sf["t"] > START  # epoch t kept in the events file
    rel = sf["t"] - json.loads(summ.read_text())["t_start"]
    assert 14.9 < rel < 17.5
    assert re.search(rf"node1: warning sensor_fault \(p_cyl\) at \+{rel:.2f} s \(\d{{4}}-\d\d-\d\d "
                     rf"\d\d:\d\d:\d\d\.\d{{3}} UTC\)", out), out
    assert f"open the dashboard:  rerun {rrd}" in out and "--bind 127.0.0.1" in out


def test_replay_of_nothing_decoded_prints_no_empty_table(tmp_path, capsys):
    p = tmp_path / "other.log"
    p.write_text("(1.000000) can0 7FF#0011223344556677\n")  # valid candump, no actuator's frame
    capsys.readouterr()
    assert main(["replay", str(p), "--fast"]) == 0
    out = capsys.readouterr().out
    assert "no actuator seen" in out and "C_t40" not in out


# ------------------------------------------------------------------ 8. consistent CLI

@pytest.mark.parametrize("node", ["0", "128", "-1"])
def test_serve_node_checked_like_bench(node, capsys):
    for argv in (["serve", "--from", "can:virtual:nc-n"], ["replay", "nothing.log"],
                 ["bench", "--to", "can:virtual:nc-n"]):
        capsys.readouterr()
        rc = main(argv + ["--node", node, "--duration", "0.1"] if argv[0] != "replay"
                  else argv + ["--node", node])
        err = capsys.readouterr().err
        assert rc == 2 and f"--node: must be in 1..127, got {node}" in one_line(err), argv


@pytest.fixture(scope="module")
def small_log(tmp_path_factory):
    p = tmp_path_factory.mktemp("nc") / "small.log"
    assert main(["bench", "--to", str(p), "--fast", "--duration", "0.5", "--start-time", str(START)]) == 0
    return p


def outputs_of(d: Path, rec: Path) -> dict[str, tuple[list, Path]]:
    """(argv, the output it writes) of every command that writes a file."""
    return {
        "simulate": (["simulate", "--duration", "0.01", "--out", d / "s.csv"], d / "s.csv"),
        "bench": (["bench", "--to", d / "b.log", "--fast", "--duration", "0.05"], d / "b.log"),
        "bench --truth": (["bench", "--to", d / "b2.log", "--fast", "--duration", "0.05",
                           "--truth", d / "t.csv"], d / "t.csv"),
        "replay --events": (["replay", rec, "--fast", "--quiet", "--events", d / "e.jsonl"], d / "e.jsonl"),
        "replay --summary": (["replay", rec, "--fast", "--quiet", "--summary", d / "s.json"], d / "s.json"),
        "replay --rrd": (["replay", rec, "--fast", "--quiet", "--rrd", d / "r.rrd"], d / "r.rrd"),
        "serve --summary": (["serve", "--from", "can:virtual:nc-o", "--duration", "0.1", "--quiet",
                             "--summary", d / "v.json"], d / "v.json"),
        "serve --record": (["serve", "--from", "can:virtual:nc-o", "--duration", "0.1", "--quiet",
                            "--record", d / "v.log"], d / "v.log"),
        "record": (["record", "--from", "can:virtual:nc-o", "--out", d / "rec.log", "--duration", "0.1"],
                   d / "rec.log"),
        "demo": (["demo", "--duration", "0.2", "--out", d / "demo"], d / "demo" / "summary.json"),
        "calibrate": (["calibrate", rec, "--out", d / "env.toml"], d / "env.toml"),
        "whatif --rrd": (["whatif", rec, "--json", "--rrd", d / "w.rrd"], d / "w.rrd"),
    }


@pytest.mark.parametrize("name", list(outputs_of(Path("d"), Path("r"))))
def test_one_overwrite_policy(name, small_log, tmp_path, capsys):
    argv, out = outputs_of(tmp_path, small_log)[name]
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("earlier\n")
    capsys.readouterr()
    rc = main([str(a) for a in argv])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert f"{out}: exists (choose another name, or pass --overwrite)" in one_line(err)
    assert out.read_bytes() == b"earlier\n"  # refused before anything was written
    others = [p for p in tmp_path.rglob("*") if p.is_file() and p != out]
    assert others == [], others  # nor any other output created
    if name in ("calibrate",):  # a 0.5 s bench is too short to fit; the policy is what counts
        return
    capsys.readouterr()
    rc = main([str(a) for a in argv] + ["--overwrite"])
    assert rc == 0, capsys.readouterr().err
    if name in ("record", "serve --record"):  # nothing arrived: no empty recording is left
        assert not out.exists()
    else:
        assert out.read_bytes() != b"earlier\n"


def test_import_uci_has_overwrite_not_no_overwrite():
    r = cli("import", "uci", "--help")
    assert "--overwrite" in r.stdout and "--no-overwrite" not in r.stdout


# ------------------------------------------------------------------ 9. clean errors

def test_serve_with_an_unknown_target_interface_is_one_line_of_ours(tmp_path):
    r = cli("serve", "--from", "can:virtual:a", "--to", "can:nosuch:x", "--record", tmp_path / "r.log",
            "--duration", "0.2")
    assert r.returncode == 2
    line = one_line(r.stderr)
    assert line.startswith("hydrotwin serve: error: can:nosuch:x: unknown python-can interface 'nosuch'")
    assert "not properly shut down" not in r.stderr
    assert not (tmp_path / "r.log").exists()  # the recorder it had opened is gone again


def test_zenoh_listen_on_an_address_not_of_this_host_is_one_line_without_rust_paths():
    # 192.0.2.1 (TEST-NET-1) is no address of this host: binding fails locally, nothing is sent
    r = cli("serve", "--from", "zenoh:hydraulics/**", "--zenoh-listen", "tcp/192.0.2.1:7447",
            "--duration", "0.2")
    assert r.returncode == 2
    line = one_line(r.stderr)
    assert line.startswith("hydrotwin serve: error: cannot open Zenoh session (listen tcp/192.0.2.1:7447): ")
    assert ".rs:" not in line and ".cargo" not in line and "/root/" not in line, line


def test_zenoh_message_strips_rust_places():
    from hydrotwin.adapters.zenoh.session import zenoh_message

    raw = ("Can not create a new TCP listener bound to tcp/192.0.2.1:7447: [192.0.2.1:7447: Cannot "
           "assign requested address (os error 99) at /root/.cargo/git/checkouts/zenoh-9c5/cc8/io/"
           "zenoh-link-commons/src/tcp.rs:61.] at /root/.cargo/git/checkouts/zenoh-9c5/cc8/io/zenoh-links")
    assert zenoh_message(Exception(raw)) == (
        "Can not create a new TCP listener bound to tcp/192.0.2.1:7447: [192.0.2.1:7447: Cannot "
        "assign requested address (os error 99)]")


# ------------------------------------------------------------------ 10. small truths

def test_dbc_says_twin_state_leak_coeff_is_the_cylinders_c_t():
    import cantools

    db = cantools.database.load_file(str(ROOT / "adapters" / "can" / "hydrotwin.dbc"))
    comment = db.get_message_by_name("TWIN_STATE").get_signal_by_name("leak_coeff").comment
    assert "cylinder" in comment and "C_t" in comment and "pump" not in comment


def test_readme_speaks_of_the_project_not_of_sessions():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    assert not re.search(r"\b(this|previous|last|earlier) session", text, re.I)
