"""Live sources behind one small protocol: ``recv(timeout) -> record | None`` and ``close()``.

``CanLiveSource`` reads a python-can bus and survives the bus going away: it marks the bus
down (one stderr line; the service's wall-clock watchdog turns the silence into stale
actuators), keeps a SocketCAN socket whose interface only went down (it receives again once the
link is up), and otherwise closes the bus and reopens it with backoff (0.1 s doubling to 1 s),
so service resumes within about a second of the bus coming back. ``ZenohLiveSource`` reads
telemetry keys from a shared session (Zenoh reconnects by itself; the session's connect
endpoints are retried, see ``hydrotwin.adapters.zenoh.session``).
"""

from __future__ import annotations

import errno
import sys
import time

from hydrotwin.adapters.errors import UserError


def _say(msg: str) -> None:
    print(f"hydrotwin: {msg}", file=sys.stderr, flush=True)


class CanLiveSource:
    """A python-can bus that survives going away (see the module docstring).

    SocketCAN: when the interface goes down the kernel reports ENETDOWN once on the bound raw
    socket (python-can raises ``CanOperationError``), ahead of the frames still queued on it,
    then the socket is silent; once the interface is up again the same socket receives again.
    So ENETDOWN keeps the socket (the queued frames are still read, none lost) and waits for the
    link; the link state is read from ``/sys/class/net/<if>/flags`` (IFF_UP), so a silent bus
    whose interface is down counts as down even without an error. Only an interface that
    vanished (or came back as a new one: another ifindex) or another error closes the bus and
    reopens it with backoff, and never while the interface is down (a socket bound then would
    report ENETDOWN at once). One outage is one ``bus lost`` line and one ``bus back`` line
    however many reopen attempts it takes."""

    kind = "can"
    LINK_CHECK_S = 0.2  # how often a silent socketcan bus looks at its interface

    def __init__(self, address: str, backoff_s: tuple[float, float] = (0.1, 1.0)) -> None:
        from hydrotwin.adapters.address import parse_address
        from hydrotwin.adapters.can.bus import open_bus

        self.address = address
        self._open = open_bus
        a = parse_address(address)
        self._sysfs = (f"/sys/class/net/{a.channel}"
                       if a.interface == "socketcan" and "/" not in a.channel else None)
        self.bus = open_bus(address)
        self._ifindex = self._read("ifindex")
        self.backoff_min, self.backoff_max = backoff_s
        self._backoff = self.backoff_min
        self._retry_at = 0.0
        self._next_link_check = 0.0
        self.down = False
        self.outages = 0
        self.reconnects = 0  # outages over: frames flow again
        self.closed = False

    def _read(self, name: str) -> str | None:
        if self._sysfs is None:
            return None
        try:
            with open(f"{self._sysfs}/{name}", encoding="ascii") as f:
                return f.read().strip()
        except OSError:
            return None

    def link_up(self) -> bool:
        """False only where the interface is known to be down or gone (SocketCAN: IFF_UP)."""
        if self._sysfs is None:
            return True
        flags = self._read("flags")
        try:
            return flags is not None and bool(int(flags, 16) & 0x1)
        except ValueError:
            return False

    def _same_interface(self) -> bool:
        return self._sysfs is None or (self._ifindex is not None and self._read("ifindex") == self._ifindex)

    def recv(self, timeout_s: float):
        if self.closed:
            return None
        if self.bus is None:
            return self._reconnect(timeout_s)
        try:
            msg = self.bus.recv(timeout_s)
        except Exception as exc:  # the interface went down or vanished
            if getattr(exc, "error_code", None) == errno.ENETDOWN and self._same_interface():
                self._mark_down(exc)  # keep the socket: it works again once the link is up
            else:
                self._lost(exc)
            return None
        if msg is None:
            now = time.monotonic()
            if self._sysfs is not None and now >= self._next_link_check:
                self._next_link_check = now + self.LINK_CHECK_S
                if not self._same_interface():
                    self._lost("interface gone")
                elif not self.down and not self.link_up():
                    self._mark_down("interface down")
            return None
        if self.down and self.link_up():  # frames again on a live link: the outage is over
            self.down = False
            self.reconnects += 1
            _say(f"{self.address}: bus back")
        return msg

    def _mark_down(self, why) -> bool:
        """Mark the bus down (one line per outage); True if this starts an outage."""
        if self.down:
            return False
        self.down = True
        self.outages += 1
        self._backoff = self.backoff_min
        _say(f"{self.address}: bus lost ({' '.join(str(why).split())}); reconnecting")
        return True

    def _lost(self, exc) -> None:
        if not self._mark_down(exc):  # a reopen that failed straight away: back off further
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
            self._ifindex = self._read("ifindex")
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
        from hydrotwin.adapters.zenoh.telemetry import ZenohTelemetrySource

        self.inner = ZenohTelemetrySource(session=session, key_expr=key_expr)
        self.address = f"zenoh:{key_expr}"
        self.down = False

    def recv(self, timeout_s: float):
        return self.inner.recv(timeout_s)

    def close(self) -> None:
        self.inner.close()
