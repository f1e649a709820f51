"""Live sources behind one small protocol: ``recv(timeout) -> record | None`` and ``close()``.

``CanLiveSource`` reads a python-can bus and survives the bus going away: a receive error
closes it, marks it down (the service's wall-clock watchdog turns the silence into stale
actuators), and reopens it with backoff (0.1 s doubling to 1 s; SocketCAN: as soon as the
interface is up again), so service resumes within about a second of the bus coming back. ``ZenohLiveSource`` reads telemetry keys from a shared session (Zenoh reconnects by
itself; the session's connect endpoints are retried).
"""

from __future__ import annotations

import sys
import time

from .errors import UserError


def _say(msg: str) -> None:
    print(f"hydrotwin: {msg}", file=sys.stderr, flush=True)


class CanLiveSource:
    """A python-can bus that survives going away (see the module docstring).

    SocketCAN: when the interface goes down the kernel reports ENETDOWN once on the bound raw
    socket (python-can raises ``CanOperationError``), then the socket just stays silent; a socket
    bound while the interface is down reports ENETDOWN again at once. So the link state is read
    from ``/sys/class/net/<if>/flags`` (IFF_UP): no reopen while it is down, and a silent bus
    whose interface is down counts as lost even without an error. One outage is one ``bus lost``
    line and one ``bus back`` line however many reopen attempts it takes."""

    kind = "can"
    LINK_CHECK_S = 0.2  # how often a silent socketcan bus looks at its interface's IFF_UP flag

    def __init__(self, address: str, backoff_s: tuple[float, float] = (0.1, 1.0)) -> None:
        from .address import parse_address
        from .can_bus import open_bus

        self.address = address
        self._open = open_bus
        a = parse_address(address)
        self._sysfs = (f"/sys/class/net/{a.channel}/flags"
                       if a.interface == "socketcan" and "/" not in a.channel else None)
        self.bus = open_bus(address)
        self.backoff_min, self.backoff_max = backoff_s
        self._backoff = self.backoff_min
        self._retry_at = 0.0
        self._next_link_check = 0.0
        self.down = False
        self.outages = 0
        self.reconnects = 0  # successful reopens (one per outage once frames flow again)
        self.closed = False

    def link_up(self) -> bool:
        """False only where the interface is known to be down (SocketCAN: IFF_UP clear)."""
        if self._sysfs is None:
            return True
        try:
            with open(self._sysfs, encoding="ascii") as f:
                return bool(int(f.read().strip(), 16) & 0x1)
        except (OSError, ValueError):
            return False  # the interface vanished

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
        if msg is None:
            now = time.monotonic()
            if self._sysfs is not None and now >= self._next_link_check:
                self._next_link_check = now + self.LINK_CHECK_S
                if not self.link_up():
                    self._lost("interface down")
            return None
        if self.down:  # the first frame after a reopen: the outage is over
            self.down = False
            self.reconnects += 1
            _say(f"{self.address}: bus back")
        return msg

    def _lost(self, exc) -> None:
        if not self.down:
            self.down = True
            self.outages += 1
            self._backoff = self.backoff_min
            _say(f"{self.address}: bus lost ({' '.join(str(exc).split())}); reconnecting")
        else:  # a reopen that failed straight away: still the same outage, back off further
            self._backoff = min(self._backoff * 2, self.backoff_max)
        try:
            self.bus.shutdown()
        except Exception:
            pass
        self.bus = None
        self._retry_at = time.monotonic() + self._backoff

    def _reconnect(self, timeout_s: float):
        now = time.monotonic()
        if now < self._retry_at:
            time.sleep(min(timeout_s, self._retry_at - now))
            return None
        if not self.link_up():  # cheap to look at: poll it at the receive timeout, no backoff
            time.sleep(timeout_s)
            return None
        try:
            self.bus = self._open(self.address)
        except UserError:
            self._backoff = min(self._backoff * 2, self.backoff_max)
            self._retry_at = time.monotonic() + self._backoff
            return None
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
