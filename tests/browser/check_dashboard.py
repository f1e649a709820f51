"""Open the Rerun dashboard of a recording in headless Chromium and save a screenshot.

    python tests/browser/check_dashboard.py [--rrd FILE] [--out docs/dashboard.png]

Without ``--rrd`` it builds a 90 s recording of the seal-failure scenario, the demo's (plant ->
sensors -> twin -> RerunDashboard, ``make_demo.py``), so the alarms show. Then: ``rerun --serve-web --bind 127.0.0.1`` serves it (gRPC and
the web viewer's HTTP both on loopback, checked), Chromium runs headless with software GL and
its DevTools endpoint on 127.0.0.1, and a small stdlib WebSocket client drives it over the
DevTools protocol: navigate, wait until the viewer has rendered the dashboard (the picture is
no longer the loading screen: many distinct colours, the efficiency surface's yellow and blue,
plot colours; stable over two shots; every panel holds saturated pixels, located by the
blueprint's shares), save the screenshot. Exit 0 when the dashboard rendered with every panel
drawn, 1 when it did not, 2 when a tool is missing. Everything is bound to loopback; all processes it
starts are ended by their pid.
"""

from __future__ import annotations

import argparse
import base64
import io
import json
import os
import shutil
import socket
import struct
import subprocess
import sys
import tempfile
import time
import urllib.parse
import urllib.request
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent.parent
# the viewer binary itself: bin/rerun is a Python wrapper that runs it as a child, and stopping
# the wrapper would leave the web server running (and busy) behind it
try:
    import rerun_cli

    RERUN = Path(rerun_cli.__file__).with_name("rerun")
except ImportError:
    RERUN = Path(sys.executable).with_name("rerun")
CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome")
CHROMIUM_FLAGS = [
    "--headless=new", "--no-sandbox", "--disable-gpu", "--use-gl=angle", "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader", "--disable-background-networking", "--disable-component-update",
    "--disable-sync", "--no-first-run", "--no-default-browser-check", "--disable-extensions",
    "--disable-default-apps", "--metrics-recording-only", "--mute-audio",
    "--remote-debugging-address=127.0.0.1", "--window-size=1600,1000",
]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_port(port: int, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        with socket.socket() as c:
            if c.connect_ex(("127.0.0.1", port)) == 0:
                return True
        time.sleep(0.1)
    return False


def listening_addresses(ports: tuple[int, ...]) -> list[str]:
    """Local addresses listening on these ports (``ss``), for the loopback check."""
    if not shutil.which("ss"):
        return []
    out = subprocess.run(["ss", "-ltnH"], capture_output=True, text=True).stdout
    addrs = [ln.split()[3] for ln in out.splitlines() if len(ln.split()) > 3]
    return [a for a in addrs if int(a.rsplit(":", 1)[1]) in ports]


# -- a minimal WebSocket client (RFC 6455), enough for the DevTools protocol ----------------
class WebSocket:
    def __init__(self, url: str, timeout: float = 30.0) -> None:
        assert url.startswith("ws://")
        hostport, _, path = url[5:].partition("/")
        host, _, port = hostport.partition(":")
        if host not in ("127.0.0.1", "localhost"):
            raise RuntimeError(f"refusing a non-loopback DevTools endpoint {host}")
        self.sock = socket.create_connection(("127.0.0.1", int(port or 80)), timeout=timeout)
        key = base64.b64encode(os.urandom(16)).decode()
        req = (f"GET /{path} HTTP/1.1\r\nHost: {hostport}\r\nUpgrade: websocket\r\n"
               f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n")
        self.sock.sendall(req.encode())
        resp = b""
        while b"\r\n\r\n" not in resp:
            chunk = self.sock.recv(4096)
            if not chunk:
                raise RuntimeError("websocket handshake: connection closed")
            resp += chunk
        head, _, self.buf = resp.partition(b"\r\n\r\n")
        if b" 101 " not in head.split(b"\r\n")[0]:
            raise RuntimeError(f"websocket handshake failed: {head[:80]!r}")
        self.next_id = 0

    def _recv_exact(self, n: int) -> bytes:
        while len(self.buf) < n:
            chunk = self.sock.recv(1 << 20)
            if not chunk:
                raise RuntimeError("websocket closed")
            self.buf += chunk
        out, self.buf = self.buf[:n], self.buf[n:]
        return out

    def send_text(self, text: str) -> None:
        data = text.encode()
        head = bytearray([0x81])
        n = len(data)
        if n < 126:
            head.append(0x80 | n)
        elif n < 1 << 16:
            head += bytes([0x80 | 126]) + struct.pack(">H", n)
        else:
            head += bytes([0x80 | 127]) + struct.pack(">Q", n)
        mask = os.urandom(4)
        head += mask
        masked = bytes(b ^ mask[i % 4] for i, b in enumerate(data))
        self.sock.sendall(bytes(head) + masked)

    def recv_text(self) -> str:
        parts = []
        while True:
            b0, b1 = self._recv_exact(2)
            n = b1 & 0x7F
            if n == 126:
                n = struct.unpack(">H", self._recv_exact(2))[0]
            elif n == 127:
                n = struct.unpack(">Q", self._recv_exact(8))[0]
            if b1 & 0x80:
                mask = self._recv_exact(4)
                payload = bytes(b ^ mask[i % 4] for i, b in enumerate(self._recv_exact(n)))
            else:
                payload = self._recv_exact(n)
            op = b0 & 0x0F
            if op == 0x8:
                raise RuntimeError("websocket closed by peer")
            if op == 0x9:  # ping: answer nothing, DevTools does not need it
                continue
            parts.append(payload)
            if b0 & 0x80:
                return b"".join(parts).decode("utf-8", "replace")

    def call(self, method: str, **params) -> dict:
        self.next_id += 1
        my_id = self.next_id
        self.send_text(json.dumps({"id": my_id, "method": method, "params": params}))
        while True:
            msg = json.loads(self.recv_text())
            if msg.get("id") == my_id:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})

    def close(self) -> None:
        try:
            self.sock.close()
        except OSError:
            pass


# -- picture analysis ----------------------------------------------------------------------
def picture_stats(png: bytes) -> dict:
    """Colour statistics of a screenshot; needs Pillow (else only the size is reported)."""
    try:
        from PIL import Image
    except ImportError:
        return {"bytes": len(png), "pillow": False}
    import numpy as np

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.int16)
    flat = img.reshape(-1, 3)
    q = (flat // 16).astype(np.int32)
    codes = q[:, 0] * 256 + q[:, 1] * 16 + q[:, 2]
    uniq, counts = np.unique(codes, return_counts=True)
    bg = uniq[np.argmax(counts)]
    r, g, b = flat[:, 0], flat[:, 1], flat[:, 2]
    yellowish = int(np.count_nonzero((r > 180) & (g > 160) & (b < 120)))  # top of the surface
    bluish = int(np.count_nonzero((b > 120) & (b > r + 40)))  # bottom of the surface, lines
    orange = int(np.count_nonzero((r > 200) & (g > 110) & (g < 190) & (b < 90)))  # estimates
    return {"bytes": len(png), "pillow": True, "width": img.shape[1], "height": img.shape[0],
            "colours": int(len(uniq)), "background_share": float(counts.max() / len(codes)),
            "background_code": int(bg), "std": float(flat.std()), "yellowish": yellowish,
            "bluish": bluish, "orange": orange}


# the viewer's chrome at 1600 x 1000: the top bar and the collapsed time panel
TOP_BAR_PX = 36
TIME_PANEL_PX = 32
PANEL_TITLE_PX = 26
MIN_CONTENT_PX = 120  # saturated pixels a panel needs to count as drawn


def panel_content(png: bytes) -> dict[str, int]:
    """Per dashboard panel: the number of saturated pixels (plot lines, markers, the surface,
    coloured log levels) inside it, away from its title bar and edges. Axes, grid lines, labels
    and the background are grey, so an empty panel scores near 0. The panels are located from
    the blueprint's own shares (``panel_fractions``)."""
    from PIL import Image
    import numpy as np

    sys.path.insert(0, str(REPO))
    from hydrotwin.adapters.rerun.blueprint import panel_fractions

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.int16)
    h, w, _ = img.shape
    sat = (img.max(axis=2) - img.min(axis=2)) >= 70
    y_lo, y_hi = TOP_BAR_PX, h - TIME_PANEL_PX
    out = {}
    for key, (fx0, fy0, fx1, fy1) in panel_fractions().items():
        x0, x1 = int(fx0 * w), int(fx1 * w)
        y0 = int(y_lo + fy0 * (y_hi - y_lo)) + PANEL_TITLE_PX
        y1 = int(y_lo + fy1 * (y_hi - y_lo))
        dx, dy = int(0.04 * (x1 - x0)), int(0.06 * (y1 - y0))
        out[key] = int(np.count_nonzero(sat[y0 + dy:y1 - dy, x0 + dx:x1 - dx]))
    return out


def looks_like_dashboard(s: dict) -> bool:
    if not s.get("pillow"):
        return s["bytes"] > 100_000
    return (s["colours"] >= 150 and s["background_share"] < 0.85 and s["yellowish"] > 200
            and s["bluish"] > 200 and s["orange"] > 50)


# -- the run -------------------------------------------------------------------------------
def find_chromium() -> str | None:
    for n in CHROMIUM_NAMES:
        p = shutil.which(n)
        if p:
            return p
    return None


def stop(proc: subprocess.Popen | None) -> None:
    if proc is None or proc.poll() is not None:
        return
    proc.terminate()
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def run(rrd: Path, out: Path, timeout_s: float = 120.0, verbose: bool = True) -> int:
    log = print if verbose else (lambda *a, **k: None)
    chromium = find_chromium()
    if chromium is None or not RERUN.exists():
        log("chromium or the rerun CLI is missing")
        return 2
    env = {**os.environ, "RERUN_ANALYTICS": "0"}
    grpc_port, web_port, dt_port = free_port(), free_port(), free_port()
    tmp = Path(tempfile.mkdtemp(prefix="hydrotwin-chromium-"))
    server = browser = None
    ws = None
    try:
        server = subprocess.Popen(
            [str(RERUN), "--serve-web", "--bind", "127.0.0.1", "--port", str(grpc_port),
             "--web-viewer-port", str(web_port), str(rrd)],
            stdout=open(tmp / "rerun.log", "wb"), stderr=subprocess.STDOUT, env=env)
        if not (wait_port(grpc_port, 30) and wait_port(web_port, 30)):
            log("rerun web viewer did not start:", (tmp / "rerun.log").read_text()[-500:])
            return 1
        addrs = listening_addresses((grpc_port, web_port))
        log("rerun listens on", addrs)
        if any(not a.startswith("127.0.0.1:") for a in addrs):
            log("rerun listens beyond loopback")
            return 1
        browser = subprocess.Popen(
            [chromium, *CHROMIUM_FLAGS, f"--remote-debugging-port={dt_port}",
             f"--user-data-dir={tmp / 'profile'}", "about:blank"],
            stdout=open(tmp / "chromium.log", "wb"), stderr=subprocess.STDOUT)
        if not wait_port(dt_port, 30):
            log("chromium DevTools did not start:", (tmp / "chromium.log").read_text()[-800:])
            return 1
        targets = json.load(urllib.request.urlopen(f"http://127.0.0.1:{dt_port}/json/list", timeout=10))
        page = next(t for t in targets if t.get("type") == "page")
        ws = WebSocket(page["webSocketDebuggerUrl"], timeout=90.0)  # a loaded machine is slow to shoot
        ws.call("Page.enable")
        ws.call("Emulation.setDeviceMetricsOverride", width=1600, height=1000, deviceScaleFactor=1,
                mobile=False)
        proxy = f"rerun+http://127.0.0.1:{grpc_port}/proxy"
        url = f"http://127.0.0.1:{web_port}/?url={urllib.parse.quote(proxy, safe='')}"
        log("opening", url)
        ws.call("Page.navigate", url=url)
        t0 = time.monotonic()
        last = None
        good = 0
        stats = {}
        png = b""
        while time.monotonic() - t0 < timeout_s:
            time.sleep(3.0)
            shot = ws.call("Page.captureScreenshot", format="png")
            png = base64.b64decode(shot["data"])
            stats = picture_stats(png)
            log(f"{time.monotonic() - t0:5.1f}s", {k: stats[k] for k in stats if k != "background_code"})
            ok = looks_like_dashboard(stats)
            if ok and stats.get("pillow"):
                content = panel_content(png)
                empty = sorted(k for k, n in content.items() if n < MIN_CONTENT_PX)
                log("   panels", content, "empty:", empty or "none")
                ok = not empty
            same = last is not None and abs(stats.get("colours", 0) - last.get("colours", 0)) < 0.1 * max(1, last.get("colours", 1))
            good = good + 1 if ok and same else (1 if ok else 0)
            last = stats
            if good >= 2:
                break
        title = ws.call("Runtime.evaluate", expression="document.title").get("result", {}).get("value")
        has_canvas = ws.call("Runtime.evaluate",
                             expression="document.querySelectorAll('canvas').length").get("result", {}).get("value")
        log("page title", repr(title), "canvases", has_canvas)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_bytes(png)
        log("saved", out, len(png), "bytes")
        if good >= 2:
            log("dashboard rendered, every panel drawn")
            return 0
        log("the page never looked like the dashboard with every panel drawn")
        return 1
    finally:
        if ws is not None:
            ws.close()
        stop(browser)
        stop(server)
        shutil.rmtree(tmp, ignore_errors=True)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rrd", type=Path, help="recording to show (default: build a 60 s demo)")
    ap.add_argument("--out", type=Path, default=REPO / "docs" / "dashboard.png")
    ap.add_argument("--seconds", type=float, default=90.0, help="length of the demo recording")
    ap.add_argument("--scenario", default="seal-failure",
                    help="scenario of the demo recording (default: the demo's seal failure at 60 s)")
    ap.add_argument("--timeout", type=float, default=120.0)
    args = ap.parse_args(argv)
    rrd = args.rrd
    tmpdir = None
    if rrd is None:
        tmpdir = tempfile.mkdtemp(prefix="hydrotwin-demo-")
        rrd = Path(tmpdir) / "demo.rrd"
        sys.path.insert(0, str(HERE))
        import make_demo

        make_demo.main(["make_demo", str(rrd), str(args.seconds), args.scenario])
    try:
        return run(rrd, args.out, args.timeout)
    finally:
        if tmpdir:
            shutil.rmtree(tmpdir, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
