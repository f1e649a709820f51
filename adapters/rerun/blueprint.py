"""The condition-monitoring dashboard layout for the Rerun viewer (a ``rerun.blueprint``).

One tab per actuator. Left: the health trends (efficiencies against the map, leakage against its
baseline, payload) over the four measured-against-estimated signals. Right: the 3-D efficiency
surface of the paper's Fig. 2 with the operating point, the cylinder with its moving piston,
the loss split of Table III / Fig. 4 and the alarms log. Entity paths come from
``hydrotwin.adapters.rerun.sink`` (``actuator_root`` and the ``*_PATH`` constants there).
"""

from __future__ import annotations

from collections.abc import Iterable

import rerun.blueprint as rrb

TIMELINE = "t"
# what the trend views show by default: the last minute of data time
TREND_WINDOW_S = 60.0

# panel titles (the browser check looks for some of them in the page)
TITLES = {
    "eff": "Efficiency vs map",
    "leak": "Leakage C_t vs baseline",
    "payload": "Payload",
    "pos": "Position mm: measured (blue) vs estimated (orange) +-1 sigma",
    "pcyl": "Cap pressure bar: measured vs Eq. (3) estimate",
    "flow": "Pump flow L/min: measured vs estimate",
    "tq": "Shaft torque N m: measured vs Eq. (5) estimate",
    "map": "Efficiency map (Fig. 2) and operating point",
    "cyl": "Cylinder",
    "loss": "Loss split kW: friction | leakage | throttling | to cylinder",
    "events": "Alarms and events",
}


def _trend(origin: str, sub: str, title: str, window: bool = True,
           legend: bool = True) -> rrb.TimeSeriesView:
    kw = {}
    if window:
        kw["time_ranges"] = rrb.VisibleTimeRange(
            TIMELINE,
            start=rrb.TimeRangeBoundary.cursor_relative(seconds=-TREND_WINDOW_S),
            end=rrb.TimeRangeBoundary.cursor_relative(),
        )
    return rrb.TimeSeriesView(origin=f"{origin}/{sub}", name=title,
                              plot_legend=rrb.PlotLegend(corner=rrb.Corner2D.RightBottom, visible=legend),
                              **kw)


def actuator_tab(name: str, origin: str) -> rrb.Container:
    """The dashboard of one actuator (``origin`` is its entity root, e.g. ``/actuators/bench/arm``)."""
    health = rrb.Vertical(
        _trend(origin, "efficiency", TITLES["eff"]),
        _trend(origin, "leakage", TITLES["leak"]),
        _trend(origin, "payload", TITLES["payload"]),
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
        column_shares=[3, 2],
    )
    right = rrb.Vertical(
        three_d,
        rrb.BarChartView(origin=f"{origin}/losses/bars", name=TITLES["loss"]),
        rrb.TextLogView(origin=f"{origin}/events", name=TITLES["events"]),
        row_shares=[3, 2, 2],
    )
    left = rrb.Vertical(health, signals, row_shares=[3, 2])
    return rrb.Horizontal(left, right, column_shares=[1, 1], name=name)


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
