"""Helpers for the Zenoh tests: free loopback ports, waiting for sessions to meet."""

from __future__ import annotations

import socket
import time

from hydrotwin.adapters.zenoh.session import SessionOptions


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def pair_options() -> tuple[SessionOptions, SessionOptions]:
    """Options for a listening session and one that connects to it, loopback only."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    return SessionOptions(listen=(ep,)), SessionOptions(mode="client", connect=(ep,))


def wait_until(cond, timeout_s: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.01)
    return bool(cond())
