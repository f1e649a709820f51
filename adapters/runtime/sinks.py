"""Where the twin's outputs go: one small protocol, one class per destination.

A ``Sink`` takes the ``Output``s of each step of the pipeline and is closed once at the end
(closing flushes; it is idempotent so a signal handler path may call it again).
"""

from __future__ import annotations

import json
import math
import threading
import time
from pathlib import Path
from typing import Protocol

from hydrotwin.twin.actuator import Output
from hydrotwin.twin.finite import json_number

from hydrotwin.adapters.errors import UserError


class Sink(Protocol):
    """``handle`` each step's outputs (blocks, and the twin's ticks while an input is silent:
    ``block.received == 0``, the stale flag set); optionally ``handle_events`` for events that
    come without an output; ``close`` once (idempotent)."""

    def handle(self, outputs: list[Output]) -> None: ...

    def close(self) -> None: ...


def event_line(ev) -> str:
    """One event as a JSON line (keys in the documented order, NaN as null)."""
    return json.dumps(ev.as_dict(), separators=(",", ":"), allow_nan=False)


class EventsFileSink:
    """Events as JSON lines; flushed at least every second so a crash loses at most that."""

    def __init__(self, path: str | Path, flush_s: float = 1.0) -> None:
        self.path = Path(path)
        try:
            self._f = open(self.path, "w", encoding="utf-8")
        except OSError as exc:
            raise UserError(f"{self.path}: cannot write events: {exc.strerror}") from None
        self.flush_s = flush_s
        self._last_flush = time.monotonic()
        self.count = 0
        self._lock = threading.Lock()

    def handle(self, outputs: list[Output]) -> None:
        with self._lock:
            if self._f is None:
                return
            for o in outputs:
                for ev in o.events:
                    self._f.write(event_line(ev) + "\n")
                    self.count += 1
            now = time.monotonic()
            if now - self._last_flush >= self.flush_s:
                self._f.flush()
                self._last_flush = now

    def handle_events(self, events) -> None:
        with self._lock:
            if self._f is None:
                return
            for ev in events:
                self._f.write(event_line(ev) + "\n")
                self.count += 1
            self._f.flush()

    def close(self) -> None:
        with self._lock:
            if self._f is not None:
                self._f.flush()
                self._f.close()
                self._f = None


class Decimator:
    """Passes one output per actuator every ``period_s`` of twin time (10 Hz for TWIN_STATE)."""

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self._next: dict[str, float] = {}

    def due(self, o: Output) -> bool:
        if o.estimate is None:
            return False
        t = o.block.t_s
        if t + 1e-9 >= self._next.get(o.actuator, -math.inf):
            # next slot on a fixed grid of twin time, so the choice does not depend on chunking
            self._next[o.actuator] = (math.floor(t / self.period_s + 1e-9) + 1) * self.period_s
            return True
        return False


def state_dict(o: Output) -> dict:
    """The twin's state of one actuator as sent on Zenoh (edge units)."""
    e = o.estimate
    from hydrotwin.twin.envelope import KINDS, FLAG_BITS

    f = json_number
    return {
        "t": round(o.block.t_s, 6), "actuator": o.actuator,
        "leak_coeff_m3_per_s_pa": f(e.leak_coeff), "leak_coeff_40c_m3_per_s_pa": f(e.leak_coeff_40c),
        "leak_baseline_40c_m3_per_s_pa": f(o.baseline_leak_40c),
        "payload_kg": f(e.payload_kg), "payload_sigma_kg": f(e.payload_sigma_kg),
        "eta_v": f(e.eta_v), "eta_m": f(e.eta_m), "eta_o": f(e.eta_o),
        "eta_o_sigma": f(e.eta_o_sigma), "eta_o_expected": f(o.expected_eta_o),
        "x_mm": f(e.x_m, 1e3), "v_mm_per_s": f(e.v_m_per_s, 1e3),
        "p_pump_bar": f(e.p_pump_pa, 1e-5), "t_oil_c": f(e.t_oil_c),
        "flags": o.flags, "active": [k for k in KINDS if o.flags & FLAG_BITS[k]],
    }


class CanTwinStateSink:
    """TWIN_STATE frames at 10 Hz per CAN actuator (``node<n>``) on a python-can bus; while the
    actuator's input is silent they keep coming, with the stale bit (the twin's ticks)."""

    def __init__(self, bus, period_s: float = 0.1, owns_bus: bool = True) -> None:
        self.bus = bus
        self.owns_bus = owns_bus
        self.decim = Decimator(period_s)
        self._seq: dict[str, int] = {}  # per actuator
        self.sent = 0
        self.errors = 0
        self.on_sent = None  # optional callback(output) for latency measurement

    def frame(self, o: Output, seq: int):
        """The TWIN_STATE frame of ``o`` (actuator ``node<n>``), None for any other actuator;
        a subclass puts it in another layout (``MachineTwinStateSink``)."""
        from hydrotwin.adapters.can.codec import TwinState, encode_twin_state

        if not o.actuator.startswith("node"):
            return None
        try:
            node = int(o.actuator[4:])
        except ValueError:
            return None
        e = o.estimate
        return encode_twin_state(TwinState(leak_coeff_m3_per_s_pa=_or_zero(e.leak_coeff_40c),
                                           eta_v=_or_zero(e.eta_v), eta_m=_or_zero(e.eta_m),
                                           flags=o.flags, seq=seq), node)

    def handle(self, outputs: list[Output]) -> None:
        for o in outputs:
            if not self.decim.due(o):
                continue
            seq = self._seq.get(o.actuator, 0)
            msg = self.frame(o, seq)
            if msg is None:
                continue
            self._seq[o.actuator] = (seq + 1) & 0xFF
            try:
                self.bus.send(msg)
                self.sent += 1
                if self.on_sent:
                    self.on_sent(o)
            except Exception:  # a bus that went away is the reconnect logic's business
                self.errors += 1

    def close(self) -> None:
        if self.owns_bus and self.bus is not None:
            try:
                self.bus.shutdown()
            except Exception:
                pass
            self.bus = None


def _or_zero(x: float | None) -> float:
    """CAN has no null, and leak_coeff's DBC range is its whole raw field (no out-of-range value
    to mean "none"): no estimate goes out as 0, as it always has."""
    v = json_number(x, digits=17)  # 17 digits: the value itself
    return 0.0 if v is None else v


class ZenohStateSink:
    """State at 10 Hz and every event on Zenoh: ``.../twin/state`` and ``.../twin/alarm``.

    Also answers queries on ``hydraulics/<machine>/<actuator>/twin/state`` with the latest state
    and recent alarms of the actuators this twin estimates.
    """

    def __init__(self, session, period_s: float = 0.1, recent_alarms: int = 20) -> None:
        from hydrotwin.adapters.zenoh.telemetry import (ALARM_KEY_TEMPLATE, STATE_KEY_TEMPLATE, JsonPublishers,
                                                        split_actuator)

        self.session = session
        self._out = JsonPublishers(session)
        self.decim = Decimator(period_s)
        self._split = split_actuator
        self._state_t = STATE_KEY_TEMPLATE
        self._alarm_t = ALARM_KEY_TEMPLATE
        self.latest: dict[str, dict] = {}
        self.alarms: dict[str, list[dict]] = {}
        self.recent = recent_alarms
        self.sent = 0
        self._lock = threading.Lock()
        self._queryable = None
        self.on_sent = None
        try:
            self._queryable = session.declare_queryable("hydraulics/*/*/twin/state", self._answer)
        except Exception:
            self._queryable = None

    def _key(self, template: str, actuator: str) -> str:
        machine, act = self._split(actuator)
        return template.format(machine=machine, actuator=act)

    def _answer(self, query) -> None:
        import zenoh

        with self._lock:
            items = list(self.latest.items())
            alarms = {k: list(v) for k, v in self.alarms.items()}
        want = zenoh.KeyExpr(str(query.key_expr))
        for actuator, st in items:
            key = self._key(self._state_t, actuator)
            if want.intersects(zenoh.KeyExpr(key)):
                body = dict(st, recent_alarms=alarms.get(actuator, []))
                query.reply(key, json.dumps(body, allow_nan=False).encode())

    def handle_events(self, events) -> None:
        for ev in events:
            d = ev.as_dict()
            with self._lock:
                lst = self.alarms.setdefault(ev.actuator, [])
                lst.append(d)
                del lst[:-self.recent]
            try:
                self._out.put(self._key(self._alarm_t, ev.actuator), d)
            except Exception:  # publishing is best effort; the events file is the record
                pass

    def handle(self, outputs: list[Output]) -> None:
        for o in outputs:
            self.handle_events(o.events)
            if self.decim.due(o):
                st = state_dict(o)
                with self._lock:
                    self.latest[o.actuator] = st
                try:
                    self._out.put(self._key(self._state_t, o.actuator), st)
                    self.sent += 1
                    if self.on_sent:
                        self.on_sent(o)
                except Exception:
                    pass

    def close(self) -> None:
        from hydrotwin.adapters.zenoh.session import release

        release(self._queryable)
        self._queryable = None
        self._out.close()


class RerunDashboardSink:
    """The Rerun dashboard behind the ``Sink`` protocol (``hydrotwin.adapters.rerun.sink`` does the work)."""

    def __init__(self, path=None, url=None, **kwargs) -> None:
        from hydrotwin.adapters.rerun.sink import RerunDashboard

        self.inner = RerunDashboard(path=path, url=url, **kwargs)

    def handle(self, outputs: list[Output]) -> None:
        self.inner.push_many(outputs)

    def handle_events(self, events) -> None:
        self.inner.log_events(events)

    def close(self) -> None:
        self.inner.close()
