"""The condition-monitoring dashboard layout for the Rerun viewer (a ``rerun.blueprint``).

One tab per actuator. Left: the health trends (efficiencies against the map, leakage against its
baseline, payload) over the four measured-against-estimated signals. Right: the 3-D efficiency
surface of the paper's Fig. 2 with the operating point, the cylinder with its moving piston,
the loss split of Table III / Fig. 4 and the alarms log. Entity paths come from
``hydrotwin.adapters.rerun.sink`` (``actuator_root`` and the ``*_PATH`` constants there).
"""

from __future__ import annotations

from collections.abc import Iterable

import rerun as rr
import rerun.blueprint as rrb

TIMELINE = "t"
# what the trend views show by default: the last minute of data time
TREND_WINDOW_S = 60.0

# panel titles (the browser check looks for some of them in the page)
TITLES = {
    "eff": "Efficiency vs map: band = map +- tolerance, x = departure",
    "leak": "Leakage C_t vs baseline",
    "payload": "Payload",
    "alarms": "Alarms: markers 2 alarm, 1 warning, 0 cleared (click one to jump); line: flags set",
    "pos": "Position mm: measured (blue) vs estimated (orange) +-1 sigma",
    "pcyl": "Cap pressure bar: measured vs Eq. (3) estimate",
    "flow": "Pump flow L/min: measured vs estimate",
    "tq": "Shaft torque N m: measured vs Eq. (5) estimate",
    "map": "Efficiency map (Fig. 2) and operating point",
    "cyl": "Cylinder",
    "loss": "Loss split kW: friction | leakage | throttling | relief | to cylinder",
    "events": "Alarms and events",
}


def _trend(origin: str, sub: str, title: str, window: bool = True,
           legend: bool = True, since_start: bool = False) -> rrb.TimeSeriesView:
    kw = {}
    if since_start:  # the whole run up to the cursor (t = 0 is the start: sink's t_origin)
        start, end = rrb.TimeRangeBoundary.absolute(seconds=0.0), rrb.TimeRangeBoundary.cursor_relative()
        kw["time_ranges"] = rrb.VisibleTimeRange(TIMELINE, start=start, end=end)
        # the query range alone leaves the plot's x axis at its own default (a minute around
        # the cursor): the axis gets the same range
        kw["axis_x"] = rrb.TimeAxis(view_range=rr.TimeRange(start=start, end=end))
    elif window:
        kw["time_ranges"] = rrb.VisibleTimeRange(
            TIMELINE,
            start=rrb.TimeRangeBoundary.cursor_relative(seconds=-TREND_WINDOW_S),
            end=rrb.TimeRangeBoundary.cursor_relative(),
        )
    return rrb.TimeSeriesView(origin=f"{origin}/{sub}", name=title,
                              plot_legend=rrb.PlotLegend(corner=rrb.Corner2D.RightBottom, visible=legend),
                              **kw)


# the layout's shares (also what tests/browser/check_dashboard.py locates the panels by)
COLUMN_SHARES = (1, 1)  # left (trends) | right (3-D, losses, events)
LEFT_ROW_SHARES = (3, 2)  # health | measured vs estimated
HEALTH_ROW_SHARES = (3, 2, 2, 2)  # efficiency | leakage | payload | alarms
RIGHT_ROW_SHARES = (3, 2, 2)  # 3-D | loss bars | events
THREE_D_SHARES = (3, 2)  # map | cylinder


def _split(lo: float, hi: float, shares) -> list[tuple[float, float]]:
    edges = [lo]
    for w in shares:
        edges.append(edges[-1] + (hi - lo) * w / sum(shares))
    return list(zip(edges[:-1], edges[1:]))


def panel_fractions() -> dict[str, tuple[float, float, float, float]]:
    """Each panel's (x0, y0, x1, y1) as fractions of the viewer's content area, from the shares."""
    (lx, rx) = _split(0.0, 1.0, COLUMN_SHARES)
    health, signals = _split(0.0, 1.0, LEFT_ROW_SHARES)
    out = {}
    for key, (y0, y1) in zip(("eff", "leak", "payload", "alarms"), _split(*health, HEALTH_ROW_SHARES)):
        out[key] = (lx[0], y0, lx[1], y1)
    cols = _split(*lx, (1, 1))
    rows = _split(*signals, (1, 1))
    for i, key in enumerate(("pos", "pcyl", "flow", "tq")):
        out[key] = (cols[i % 2][0], rows[i // 2][0], cols[i % 2][1], rows[i // 2][1])
    three_d, loss, events = _split(0.0, 1.0, RIGHT_ROW_SHARES)
    for key, (x0, x1) in zip(("map", "cyl"), _split(*rx, THREE_D_SHARES)):
        out[key] = (x0, three_d[0], x1, three_d[1])
    out["loss"] = (rx[0], loss[0], rx[1], loss[1])
    out["events"] = (rx[0], events[0], rx[1], events[1])
    return out


def actuator_tab(name: str, origin: str) -> rrb.Container:
    """The dashboard of one actuator (``origin`` is its entity root, e.g. ``/actuators/bench/arm``)."""
    health = rrb.Vertical(
        _trend(origin, "efficiency", TITLES["eff"]),
        _trend(origin, "leakage", TITLES["leak"]),
        _trend(origin, "payload", TITLES["payload"]),
        _trend(origin, "alarms", TITLES["alarms"], since_start=True),
        row_shares=list(HEALTH_ROW_SHARES),
        name="Health",
    )
    signals = rrb.Grid(
        _trend(origin, "signals/position_mm", TITLES["pos"], legend=False),
        _trend(origin, "signals/cap_pressure_bar", TITLES["pcyl"], legend=False),
        _trend(origin, "signals/pump_flow_lpm", TITLES["flow"], legend=False),
        _trend(origin, "signals/torque_nm", TITLES["tq"], legend=False),
        grid_columns=2,
        name="Measured vs estimated",
    )
    three_d = rrb.Horizontal(
        rrb.Spatial3DView(origin=f"{origin}/map", name=TITLES["map"], background=[24, 24, 28],
                          eye_controls=rrb.EyeControls3D(position=(2.0, -1.4, 1.9),
                                                         look_target=(0.5, 0.5, 0.45),
                                                         eye_up=(0.0, 0.0, 1.0))),
        rrb.Spatial3DView(origin=f"{origin}/cylinder", name=TITLES["cyl"], background=[24, 24, 28],
                          eye_controls=rrb.EyeControls3D(position=(1.1, -1.1, 0.55),
                                                         look_target=(0.0, 0.0, 0.4),
                                                         eye_up=(0.0, 0.0, 1.0))),
        column_shares=list(THREE_D_SHARES),
    )
    right = rrb.Vertical(
        three_d,
        rrb.BarChartView(origin=f"{origin}/losses/bars", name=TITLES["loss"]),
        rrb.TextLogView(origin=f"{origin}/events", name=TITLES["events"]),
        row_shares=list(RIGHT_ROW_SHARES),
    )
    left = rrb.Vertical(health, signals, row_shares=list(LEFT_ROW_SHARES))
    return rrb.Horizontal(left, right, column_shares=list(COLUMN_SHARES), name=name)


def dashboard(actuators: Iterable[tuple[str, str]]) -> rrb.Blueprint:
    """The whole dashboard for ``(name, entity root)`` pairs, one tab each."""
    tabs = [actuator_tab(n, o) for n, o in actuators]
    if not tabs:
        root: rrb.Container = rrb.Vertical(rrb.TextLogView(origin="/", name=TITLES["events"]))
    elif len(tabs) == 1:
        root = tabs[0]
    else:
        root = rrb.Tabs(*tabs)
    return rrb.Blueprint(
        root,
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline=TIMELINE),
        auto_layout=False,
        auto_views=False,
    )


def whatif_view(root: str, name: str) -> rrb.TimeSeriesView:
    """The what-if panel of ``hydrotwin whatif --rrd``: cumulative shaft energy of the recording
    and of each alternative circuit on the same duty cycle (``root`` is ``<actuator>/whatif``)."""
    return rrb.TimeSeriesView(origin=root, name=f"{name}: shaft energy kJ, recorded vs alternatives",
                              plot_legend=rrb.PlotLegend(corner=rrb.Corner2D.LeftTop, visible=True))
