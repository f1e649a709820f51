"""What the twin raised, said so a person can read it: warnings and alarms counted apart, each
raise with its time since the start of the data and in UTC.

Events keep their epoch ``t`` (Unix seconds) in ``events.jsonl`` and on Zenoh; only the printed
text shows relative time. :class:`EventTally` is fed every output by the pipeline;
:class:`ConsoleEvents` is the live sink that prints each raise as it happens.
"""

from __future__ import annotations

import math
import sys
from datetime import datetime, timezone

SEVERITIES = ("alarm", "warning", "info")
KEEP_PER_ACTUATOR = 50  # raises listed per actuator in the summary (the counts are complete)


def utc(t: float) -> str:
    """Epoch seconds as ``2026-12-15 19:52:01.234 UTC`` ("-" when not a time)."""
    if not math.isfinite(t):
        return "-"
    try:
        d = datetime.fromtimestamp(t, tz=timezone.utc)
    except (OverflowError, OSError, ValueError):
        return "-"
    return d.strftime("%Y-%m-%d %H:%M:%S.") + f"{d.microsecond // 1000:03d} UTC"


def when(t: float, t0: float) -> str:
    """``+62.36 s (2026-12-15 19:52:01.234 UTC)``: since ``t0`` (the start of the data), and UTC."""
    rel = f"+{t - t0:.2f} s" if math.isfinite(t0) and math.isfinite(t) else "+? s"
    return f"{rel} ({utc(t)})"


def event_line(e, t0: float) -> str:
    """One readable line for a raised event."""
    return (f"{e.actuator}: {e.severity.upper()} {e.kind} {e.state} at {when(e.t, t0)}: "
            f"{e.message}")


class EventTally:
    """Raised events per actuator: counts by severity and kind, and the first raises with t."""

    def __init__(self) -> None:
        self.counts: dict[str, dict[str, dict[str, int]]] = {}  # actuator -> severity -> kind -> n
        self.raised: dict[str, list[dict]] = {}

    def add(self, events) -> None:
        for e in events:
            if e.state != "raised":
                continue
            sev = self.counts.setdefault(e.actuator, {}).setdefault(e.severity, {})
            sev[e.kind] = sev.get(e.kind, 0) + 1
            lst = self.raised.setdefault(e.actuator, [])
            if len(lst) < KEEP_PER_ACTUATOR:
                d = {"t": round(e.t, 6), "kind": e.kind, "severity": e.severity}
                if getattr(e, "sensor", None) is not None:
                    d["sensor"] = e.sensor
                lst.append(d)

    def into_summary(self, actuators: dict, t0: float) -> None:
        """Per actuator: ``alarms`` and ``warnings`` ({kind: raises} of that severity only),
        ``notes`` (info), ``raised`` (the first raises: epoch ``t``, ``t_rel_s`` from ``t0``)."""
        for name, a in actuators.items():
            c = self.counts.get(name, {})
            a["alarms"] = dict(sorted(c.get("alarm", {}).items()))
            a["warnings"] = dict(sorted(c.get("warning", {}).items()))
            if c.get("info"):
                a["notes"] = dict(sorted(c["info"].items()))
            a["raised"] = [dict(r, t_rel_s=round(r["t"] - t0, 3) if math.isfinite(t0) else None)
                           for r in self.raised.get(name, [])]


class ConsoleEvents:
    """Live sink: each raised warning or alarm as one line on stderr, time since the first data
    and UTC. Clears are not printed (the events file has them)."""

    def __init__(self, prefix: str = "hydrotwin", out=None) -> None:
        self.prefix = prefix
        self.out = out
        self.t0 = math.nan

    def _print(self, events) -> None:
        for e in events:
            if e.state == "raised" and e.severity in ("warning", "alarm"):
                print(f"{self.prefix}: {event_line(e, self.t0)}", file=self.out or sys.stderr,
                      flush=True)

    def handle(self, outputs) -> None:
        for o in outputs:
            if not math.isfinite(self.t0):
                self.t0 = o.block.t_s
            if o.events:
                self._print(o.events)

    def handle_events(self, events) -> None:
        self._print(events)

    def close(self) -> None:
        pass
