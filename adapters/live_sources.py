"""Live sources behind one small protocol: ``recv(timeout) -> record | None`` and ``close()``.

``CanLiveSource`` reads a python-can bus and survives the bus going away: a receive error
closes it, marks it down (the service turns that into stale actuators), and reopens it with
backoff (0.1 s doubling to 1 s), so service resumes within about a second of the bus coming
back. ``ZenohLiveSource`` reads telemetry keys from a shared session (Zenoh reconnects by
itself; the session's connect endpoints are retried).
"""

from __future__ import annotations

import sys
import time

from .errors import UserError


def _say(msg: str) -> None:
    print(f"hydrotwin: {msg}", file=sys.stderr, flush=True)


class CanLiveSource:
    kind = "can"

    def __init__(self, address: str, backoff_s: tuple[float, float] = (0.1, 1.0)) -> None:
        from .can_bus import open_bus

        self.address = address
        self._open = open_bus
        self.bus = open_bus(address)
        self.backoff_min, self.backoff_max = backoff_s
        self._backoff = self.backoff_min
        self._retry_at = 0.0
        self.down = False
        self.outages = 0
        self.closed = False

    def recv(self, timeout_s: float):
        if self.closed:
            return None
        if self.bus is None:
            return self._reconnect(timeout_s)
        try:
            msg = self.bus.recv(timeout_s)
        except Exception as exc:  # the interface went down or vanished
            self._lost(exc)
            return None
        return msg

    def _lost(self, exc: BaseException) -> None:
        self.down = True
        self.outages += 1
        _say(f"{self.address}: bus lost ({' '.join(str(exc).split())}); reconnecting")
        try:
            self.bus.shutdown()
        except Exception:
            pass
        self.bus = None
        self._backoff = self.backoff_min
        self._retry_at = time.monotonic() + self._backoff

    def _reconnect(self, timeout_s: float):
        now = time.monotonic()
        if now < self._retry_at:
            time.sleep(min(timeout_s, self._retry_at - now))
            return None
        try:
            self.bus = self._open(self.address)
        except UserError:
            self._backoff = min(self._backoff * 2, self.backoff_max)
            self._retry_at = time.monotonic() + self._backoff
            return None
        self.down = False
        _say(f"{self.address}: bus back")
        return None

    def send(self, msg) -> None:
        """Send on the same bus (TWIN_STATE back onto the bus the telemetry came from)."""
        if self.bus is None:
            raise OSError(f"{self.address}: bus is down")
        self.bus.send(msg)

    def shutdown(self) -> None:
        self.close()

    def close(self) -> None:
        self.closed = True
        if self.bus is not None:
            try:
                self.bus.shutdown()
            except Exception:
                pass
            self.bus = None


class ZenohLiveSource:
    kind = "zenoh"

    def __init__(self, session, key_expr: str) -> None:
        from .zenoh_telemetry import ZenohTelemetrySource

        self.inner = ZenohTelemetrySource(session=session, key_expr=key_expr)
        self.address = f"zenoh:{key_expr}"
        self.down = False

    def recv(self, timeout_s: float):
        return self.inner.recv(timeout_s)

    def close(self) -> None:
        self.inner.close()
