"""A Zenoh router on loopback for the link-fault tests and the live soak (there is no zenohd here).

    python benchmarks/zenoh_router.py PORT        # router listening on tcp/127.0.0.1:PORT, until SIGTERM/SIGINT

Scouting is off (multicast and gossip) and it listens on loopback only. Prints ``ready`` on
stdout once the session is open.
"""

from __future__ import annotations

import signal
import sys
import threading


def main(argv: list[str]) -> int:
    port = int(argv[0])
    from hydrotwin.adapters.zenoh.session import SessionOptions, open_session

    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    opts = SessionOptions(mode="router", listen=(f"tcp/127.0.0.1:{port}",))
    with open_session(opts):
        print("ready", flush=True)
        while not stop.wait(0.2):
            pass
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
