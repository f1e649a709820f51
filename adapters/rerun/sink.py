"""Rerun sink: the twin's ``Output`` stream as a condition-monitoring dashboard.

``RerunDashboard(path="run.rrd")`` writes a recording file; ``RerunDashboard(url="rerun+http://127.0.0.1:9876/proxy")``
streams to a running viewer or server over gRPC. It never starts a viewer or a server.

Each actuator ``<name>`` lives under ``/actuators/<name>`` (``actuator_root``; a ``/`` in the name
nests, ``bench/arm`` -> ``/actuators/bench/arm``):

==============================================  ==================================================
``signals/position_mm/{measured,estimated,upper,lower}``  block mean vs filter, +-1 sigma band
``signals/cap_pressure_bar/...``                 estimate from Eq. (3): (m (g + a) + B v) / A_p
``signals/pump_flow_lpm/...``                    estimate g_q eta_v D n (pump side of Eq. 1)
``signals/torque_nm/...``                        estimate D p_s / (2 pi eta_m) (Eq. 5 on the shaft)
``leakage/{current,ref_40c,upper,lower,baseline}``  C_t in mL/min per bar (Eq. 7 referral)
``payload/{estimated,upper,lower}``              kg
``efficiency/{eta_v,eta_m,eta_o,eta_o_upper,eta_o_lower,eta_v_map,eta_m_map,eta_o_map}``  Eqs. 6-9
``losses/kw/{friction,leakage,throttling,relief,to_cylinder}``  scalars, and ``losses/bars`` (BarChart)
``status/{flags,oil_temp_c,pump_pressure_bar}``
``events``                                       TextLog: warning -> WARN, alarm -> ERROR, cleared -> INFO
``alarms/<kind>``, ``alarms/active``             a marker per event (2 alarm, 1 warning, 0 cleared);
                                                 the number of flags set
``efficiency/{band_upper,band_lower,departure}``  the envelope band (map +- eff_tol), departures
``map/surface`` (static Mesh3D), ``map/axes``, ``map/operating_point``, ``map/trail``
``cylinder/barrel`` (static), ``cylinder/piston`` (Transform3D: z = x), ``cylinder/piston/{head,rod,load}``
==============================================  ==================================================

Time is data time: the duration timeline ``t``, seconds since the whole second before the first
data the sink saw (``Block.t_s`` minus ``t_origin``: a CAN recording's clock is the epoch); the wall-clock ``log_time`` and
``log_tick`` timelines and the wall-clock start-time property are off, and the recording id is
derived from ``source`` (or the path/url), so the same input gives the same data (Rerun's row ids
still differ between runs). Series are buffered and sent as columns (``send_columns``) when they
span ``flush_span_s`` of data time or ``flush_wall_s`` of wall time has passed (``math.inf`` for a
replay's file: data faster than real time, read after the run; with N actuators interleaved, a
wall-clock flush would cut each one's series into chunks of 1/N the data), or hold
``flush_rows`` series rows in all (a minute of ten actuators: what a replay of many actuators
buffers stays bounded), and on ``close``
(Rerun's file sink keeps about 1.5 kB of metadata per chunk in memory until it writes the
file's footer, so a fast replay sends one chunk per series a minute of data, not one per 5 s;
and after ``rotate_chunks`` chunks, about 30 MB of it, a file sink closes the file and goes on
in ``<stem>.001.rrd``, ``.002``, ... with the same recording id, so a service running for days
stays flat and the viewer shows the segments as one recording). Series are decimated to
``series_hz`` (the first block of each 1/series_hz slot of data time) unless ``full_rate``; the
3-D scene to ``spatial_hz``, the loss bars to ``bars_hz`` (a BarChart row costs ~0.4 ms to
build: no columnar form for tensors). Events are logged at once.

A live sink (``flush_wall_s`` finite) paces itself: a flush waits until the last one's cost is
at most ``flush_share`` (a fifth) of the time since it, so a fleet's viewer gets its data later
instead of the worker falling behind (every 0.5 s, 100 actuators' flushes needed 2.2 cores).
The blueprint (one tab an actuator) goes out at the first flush after new actuators come, and
at most once every 20 times the last one's cost: one sent at each new actuator took 27 s of CPU
as 100 joined a viewer.

The expected readings and the loss split are the twin's (``Output.derived``, computed by
``hydrotwin.twin.derived`` with the filter's Eq. (3) when the sink first asks, i.e. only for the
rows it keeps); the sink only converts units and logs them.
"""

from __future__ import annotations

import functools
import math
import os
import time
import uuid
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

os.environ.setdefault("RERUN_ANALYTICS", "0")

import rerun as rr  # noqa: E402

from hydrotwin.twin import physics as ph  # noqa: E402
from hydrotwin.twin.blocks import CH  # noqa: E402
from hydrotwin.twin.envelope import FLAG_BITS, Event  # noqa: E402
from hydrotwin.twin.params import Params  # noqa: E402
from hydrotwin.twin.actuator import Output  # noqa: E402
from hydrotwin.twin.derived import LOSS_NAMES  # noqa: E402
from hydrotwin.twin.units import M3S_PER_LPM, PA_PER_BAR  # noqa: E402

from hydrotwin.adapters.rerun.blueprint import TIMELINE, dashboard  # noqa: E402

APPLICATION_ID = "hydrotwin"

# efficiency-map scene: p 100-220 bar and T 25-70 C onto [0, 1] x [0, 1]; eta_o lifted to z
MAP_P_BAR = (100.0, 220.0)
MAP_T_C = (25.0, 70.0)
MAP_ETA_BASE = 0.70
MAP_Z_SCALE = 5.0
MAP_GRID = (25, 19)  # pressure x temperature vertices

# unit factors at the edge (from twin.units)
LPM_PER_M3S = 1.0 / M3S_PER_LPM
ML_MIN_PER_BAR_PER_SI = PA_PER_BAR * 1e3 / M3S_PER_LPM  # m3/(s Pa) -> mL/min per bar

_BLUE, _ORANGE, _GREY, _GREEN, _RED, _PURPLE = (
    (80, 160, 255), (255, 160, 40), (150, 150, 150), (90, 200, 90), (230, 60, 60), (190, 120, 255))
_BAND = 1.0  # width of the sigma-band lines


def _signal_series(sig: str, estimate: str) -> tuple[tuple[str, str, tuple[int, int, int], float], ...]:
    """A measured signal's rows: the reading, the twin's expected value and its +-1 sigma band."""
    return ((f"signals/{sig}/measured", "measured", _BLUE, 2.0),
            (f"signals/{sig}/estimated", estimate, _ORANGE, 2.0),
            (f"signals/{sig}/upper", "est +1 sigma", _GREY, _BAND),
            (f"signals/{sig}/lower", "est -1 sigma", _GREY, _BAND))


# (path under the actuator root, legend name, colour, width); the row layout of the buffer
SERIES: tuple[tuple[str, str, tuple[int, int, int], float], ...] = (
    *_signal_series("position_mm", "estimated"),
    *_signal_series("cap_pressure_bar", "estimated (Eq. 3)"),
    *_signal_series("pump_flow_lpm", "estimated"),
    *_signal_series("torque_nm", "estimated (Eq. 5)"),
    ("leakage/current", "C_t at oil temp [mL/min/bar]", _BLUE, 1.5),
    ("leakage/ref_40c", "C_t referred to 40 C", _ORANGE, 2.0),
    ("leakage/upper", "40 C +1 sigma", _GREY, _BAND),
    ("leakage/lower", "40 C -1 sigma", _GREY, _BAND),
    ("leakage/baseline", "healthy baseline (40 C)", _GREEN, 2.0),
    ("payload/estimated", "payload [kg]", _ORANGE, 2.0),
    ("payload/upper", "+1 sigma", _GREY, _BAND),
    ("payload/lower", "-1 sigma", _GREY, _BAND),
    ("efficiency/eta_v", "eta_v est", _BLUE, 1.5),
    ("efficiency/eta_m", "eta_m est", _PURPLE, 1.5),
    ("efficiency/eta_o", "eta_o est", _ORANGE, 2.5),
    ("efficiency/eta_o_upper", "eta_o +1 sigma", _GREY, _BAND),
    ("efficiency/eta_o_lower", "eta_o -1 sigma", _GREY, _BAND),
    ("efficiency/eta_v_map", "eta_v map", (140, 190, 255), 1.0),
    ("efficiency/eta_m_map", "eta_m map", (220, 180, 255), 1.0),
    ("efficiency/eta_o_map", "eta_o map (expected)", _GREEN, 2.0),
    ("efficiency/band_upper", "map + tolerance", (60, 140, 60), 1.0),
    ("efficiency/band_lower", "map - tolerance: departure below", (60, 140, 60), 1.0),
    ("efficiency/departure", "efficiency departure", _RED, 6.0),
    ("losses/kw/friction", "friction [kW]", _RED, 1.5),
    ("losses/kw/leakage", "leakage [kW]", _BLUE, 1.5),
    ("losses/kw/throttling", "throttling [kW]", _ORANGE, 1.5),
    ("losses/kw/relief", "relief [kW]", _PURPLE, 1.5),
    ("losses/kw/to_cylinder", "to cylinder [kW]", _GREEN, 1.5),
    ("status/flags", "TWIN_STATE flags", _RED, 1.5),
    ("alarms/active", "active alarms and warnings", (240, 220, 60), 1.5),
    ("status/oil_temp_c", "oil [C]", _ORANGE, 1.5),
    ("status/pump_pressure_bar", "pump [bar]", _BLUE, 1.5),
)
SERIES_INDEX = {p: i for i, (p, *_rest) in enumerate(SERIES)}
# drawn as markers, not lines (the width is the marker size)
POINT_SERIES = {"efficiency/departure"}
# alarm markers (``alarms/<kind>``): 2 alarm raised, 1 warning raised, 0 cleared
ALARM_LEVEL = {"alarm": 2.0, "warning": 1.0}
_KIND_COLOURS = (_RED, _ORANGE, _PURPLE, _BLUE, _GREEN, (240, 220, 60), (0, 200, 200), (255, 120, 200))

# the most of a live sink's wall time its flushes may take (what a viewer's latency gives way
# to), and the blueprints of actuators joining one by one
FLUSH_SHARE = 0.2
# the longest a paced flush holds its caller at once (a push_many): the rest of the round's
# actuators go in the calls after (100 actuators' flush at once held a worker 0.5-0.9 s)
FLUSH_SLICE_S = 0.01
BLUEPRINT_SHARE = 0.05

LEVELS = {"warning": rr.TextLogLevel.WARN, "alarm": rr.TextLogLevel.ERROR}


def actuator_root(name: str) -> str:
    """Entity root of an actuator: ``/actuators/<name>``, each ``/``-part escaped."""
    parts = [p for p in str(name).split("/") if p] or ["unnamed"]
    return "/actuators/" + "/".join(rr.escape_entity_path_part(p) for p in parts)


def event_level(ev: Event) -> str:
    """TextLog level of an event: cleared -> INFO, else warning -> WARN, alarm -> ERROR."""
    if ev.state == "cleared":
        return rr.TextLogLevel.INFO
    return LEVELS.get(ev.severity, rr.TextLogLevel.WARN)


def map_xyz(p_bar, t_c, eta_o) -> np.ndarray:
    """Scene coordinates of (pump pressure, oil temperature, eta_o) in the map view."""
    x = (np.asarray(p_bar, dtype=float) - MAP_P_BAR[0]) / (MAP_P_BAR[1] - MAP_P_BAR[0])
    y = (np.asarray(t_c, dtype=float) - MAP_T_C[0]) / (MAP_T_C[1] - MAP_T_C[0])
    z = MAP_Z_SCALE * (np.asarray(eta_o, dtype=float) - MAP_ETA_BASE)
    return np.stack(np.broadcast_arrays(x, y, z), axis=-1)


def efficiency_mesh(params: Params, grid: tuple[int, int] = MAP_GRID):
    """Vertices, triangles and colours of eta_o over 100-220 bar x 25-70 C (Fig. 2, Eqs. 6-9)."""
    n_p, n_t = grid
    p_bar = np.linspace(*MAP_P_BAR, n_p)
    t_c = np.linspace(*MAP_T_C, n_t)
    P, T = np.meshgrid(p_bar, t_c, indexing="ij")
    eta_o = np.asarray(ph.efficiency_map(P * PA_PER_BAR, T, params.efficiency, params.fluid)[2])
    verts = map_xyz(P, T, eta_o).reshape(-1, 3)
    idx = np.arange(n_p * n_t).reshape(n_p, n_t)
    a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()
    c, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    tris = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)]).astype(np.uint32)
    lo, hi = float(eta_o.min()), float(eta_o.max())
    s = ((eta_o.ravel() - lo) / max(hi - lo, 1e-9))[:, None]
    # dark blue (low) to yellow (high)
    colors = ((1 - s) * np.array([40, 60, 160]) + s * np.array([250, 220, 60])).astype(np.uint8)
    return verts, tris, colors, eta_o


def derived_row(out: Output, params: Params, eff_tol: float = 0.03) -> tuple[list[float], dict]:
    """One buffer row (``SERIES`` order, display units, NaN where unknown) and the 3-D extras."""
    b, e = out.block, out.estimate
    m = b.mean.tolist()  # Python floats: the same doubles, without numpy's per-scalar cost
    nan = math.nan
    row = [nan] * len(SERIES)

    def put(path: str, v: float) -> None:
        row[SERIES_INDEX[path]] = float(v)

    p_pump, p_cyl = m[CH["p_pump_pa"]], m[CH["p_cyl_pa"]]
    q_meas, t_oil = m[CH["q_pump_m3_per_s"]], m[CH["t_oil_c"]]
    put("signals/position_mm/measured", m[CH["x_m"]] * 1e3)
    put("signals/cap_pressure_bar/measured", p_cyl / PA_PER_BAR)
    put("signals/pump_flow_lpm/measured", q_meas * LPM_PER_M3S)
    put("signals/torque_nm/measured", m[CH["tq_shaft_nm"]])
    put("status/flags", out.flags)
    put("alarms/active", bin(int(out.flags)).count("1"))
    put("status/oil_temp_c", t_oil)
    put("status/pump_pressure_bar", p_pump / PA_PER_BAR)
    put("leakage/baseline", out.baseline_leak_40c * ML_MIN_PER_BAR_PER_SI)
    put("efficiency/eta_o_map", out.expected_eta_o)
    # the envelope as a band: the map +- the monitor's tolerance (a departure is below the band)
    put("efficiency/band_upper", out.expected_eta_o + eff_tol)
    put("efficiency/band_lower", out.expected_eta_o - eff_tol)
    extra: dict = {"x_m": m[CH["x_m"]], "op": None, "losses": None}
    # eta_v_map / eta_m_map are filled in per flush, vectorised (fill_map_columns)
    if e is None:
        return row, extra

    extra["x_m"] = e.x_m
    put("signals/position_mm/estimated", e.x_m * 1e3)
    s_x = getattr(e, "x_sigma_m", nan)
    put("signals/position_mm/upper", (e.x_m + s_x) * 1e3)
    put("signals/position_mm/lower", (e.x_m - s_x) * 1e3)
    k = ML_MIN_PER_BAR_PER_SI
    put("leakage/current", e.leak_coeff * k)
    put("leakage/ref_40c", e.leak_coeff_40c * k)
    put("leakage/upper", e.leak_coeff_40c * math.exp(e.leak_log_sigma) * k)
    put("leakage/lower", e.leak_coeff_40c * math.exp(-e.leak_log_sigma) * k)
    put("payload/estimated", e.payload_kg)
    put("payload/upper", e.payload_kg + e.payload_sigma_kg)
    put("payload/lower", e.payload_kg - e.payload_sigma_kg)
    put("efficiency/eta_v", e.eta_v)
    put("efficiency/eta_m", e.eta_m)
    put("efficiency/eta_o", e.eta_o)
    put("efficiency/eta_o_upper", e.eta_o + e.eta_o_sigma)
    put("efficiency/eta_o_lower", e.eta_o - e.eta_o_sigma)
    if out.flags & FLAG_BITS["efficiency"]:
        put("efficiency/departure", e.eta_o)
    d = out.derived
    if d is not None:  # the twin's derived quantities (twin/derived.py), only unit-converted here
        for sig, val, sd, f in (("cap_pressure_bar", d.p_cyl_pa, d.p_cyl_sigma_pa, 1 / PA_PER_BAR),
                                ("pump_flow_lpm", d.q_pump_m3_per_s, d.q_pump_sigma_m3_per_s, LPM_PER_M3S),
                                ("torque_nm", d.tq_shaft_nm, d.tq_shaft_sigma_nm, 1.0)):
            put(f"signals/{sig}/estimated", val * f)
            put(f"signals/{sig}/upper", (val + sd) * f)
            put(f"signals/{sig}/lower", (val - sd) * f)
        losses = tuple(v / 1e3 for v in d.losses_w())
        if all(math.isfinite(v) for v in losses):
            for name, v in zip(LOSS_NAMES, losses):
                put(f"losses/kw/{name}", v)
            extra["losses"] = losses
    p_s = e.p_pump_pa
    if (math.isfinite(p_s) and math.isfinite(e.t_oil_c) and math.isfinite(e.eta_o)
            and MAP_P_BAR[0] <= p_s / PA_PER_BAR <= MAP_P_BAR[1]
            and MAP_T_C[0] <= e.t_oil_c <= MAP_T_C[1]):
        extra["op"] = (p_s / PA_PER_BAR, e.t_oil_c, e.eta_o)
    return row, extra


@functools.cache
def _series_styles() -> tuple[tuple[str, rr.SeriesLines | rr.SeriesPoints], ...]:
    """Each series' line or marker style, built once: every actuator logs the same ones (their
    construction was half of an actuator's static scene)."""
    return tuple((path, rr.SeriesPoints(names=name, colors=[color], markers="cross", marker_sizes=width)
                  if path in POINT_SERIES else rr.SeriesLines(names=name, colors=[color], widths=width))
                 for path, name, color, width in SERIES)


def fill_map_columns(data: np.ndarray, params: Params) -> None:
    """Map eta_v / eta_m (Eqs. 7-9) at each row's pump pressure and oil temperature, in place;
    NaN outside the map's 100-220 bar x 25-70 C."""
    p_bar = data[:, SERIES_INDEX["status/pump_pressure_bar"]]
    t_c = data[:, SERIES_INDEX["status/oil_temp_c"]]
    with np.errstate(invalid="ignore"):
        ok = ((p_bar >= MAP_P_BAR[0]) & (p_bar <= MAP_P_BAR[1])
              & (t_c >= MAP_T_C[0]) & (t_c <= MAP_T_C[1]))
    ev = np.full(len(data), np.nan)
    em = np.full(len(data), np.nan)
    if ok.any():
        v, m, _ = ph.efficiency_map(p_bar[ok] * PA_PER_BAR, t_c[ok], params.efficiency, params.fluid)
        ev[ok], em[ok] = v, m
    data[:, SERIES_INDEX["efficiency/eta_v_map"]] = ev
    data[:, SERIES_INDEX["efficiency/eta_m_map"]] = em


@dataclass
class _Actuator:
    name: str
    root: str
    params: Params
    series_slot: int = -(2**62)
    spatial_slot: int = -(2**62)
    bars_slot: int = -(2**62)
    t: list[float] = field(default_factory=list)
    rows: list[list[float]] = field(default_factory=list)
    sp_t: list[float] = field(default_factory=list)
    sp_x: list[float] = field(default_factory=list)
    sp_load_rgb: list[tuple[int, int, int]] = field(default_factory=list)
    sp_op: list[tuple[float, tuple]] = field(default_factory=list)
    sp_loss: list[tuple[float, tuple]] = field(default_factory=list)
    trail: deque = field(default_factory=lambda: deque(maxlen=50))
    alarm_kinds: set = field(default_factory=set)


class RerunDashboard:
    """Logs ``Output`` objects to one Rerun recording (file or gRPC), with the dashboard blueprint.

    ``push(out)`` / ``push_many(outs)`` buffer; ``log_events(events)`` logs events that come without
    an output (stale telemetry); ``flush()`` sends buffered columns; ``close()`` flushes, finishes
    the file and disconnects (idempotent, bounded by ``flush_timeout_s``).
    """

    def __init__(self, path: str | os.PathLike | None = None, url: str | None = None, *,
                 params: Params | None = None, params_for: dict[str, Params] | None = None,
                 source: str | None = None, recording_id: str | None = None,
                 series_hz: float = 10.0, spatial_hz: float = 5.0, bars_hz: float = 1.0,
                 full_rate: bool = False,
                 flush_span_s: float | None = None, flush_wall_s: float | None = None,
                 flush_rows: int = 6000, flush_share: float | None = FLUSH_SHARE,
                 trail_points: int = 50, rotate_chunks: int | None = 20_000,
                 actuators: Iterable[str] = (), flush_timeout_s: float = 5.0,
                 eff_tol: float | None = None) -> None:
        if (path is None) == (url is None):
            raise ValueError("RerunDashboard needs exactly one of path= or url=")
        if min(series_hz, spatial_hz, bars_hz) <= 0:
            raise ValueError("series_hz, spatial_hz and bars_hz must be positive")
        self.path = None if path is None else os.fspath(path)
        self.url = url
        self.params = params or Params()
        self.params_for = dict(params_for or {})
        self.series_hz = float(series_hz)
        self.spatial_hz = float(spatial_hz)
        self.bars_hz = min(float(bars_hz), self.spatial_hz)  # a bar row needs a 3-D row
        self.full_rate = bool(full_rate)
        # a viewer wants its data within half a second; a file is read later
        self.flush_span_s = float(flush_span_s if flush_span_s is not None else (60.0 if url is None else 0.5))
        self.flush_wall_s = float(flush_wall_s if flush_wall_s is not None else (5.0 if url is None else 0.5))
        self.trail_points = int(trail_points)
        # a file sink keeps every chunk's metadata for the footer until the file is closed, so a
        # service that runs for days starts a new segment (<stem>.001.rrd, ...) every so many
        # chunks: the same recording id, so the viewer shows the segments as one recording
        self.rotate_chunks = int(rotate_chunks) if (rotate_chunks and url is None) else None
        self.segments: list[str] = [] if self.path is None else [self.path]
        self._chunks = 0  # chunks (or logged rows) sent to the current file
        self.flush_timeout_s = float(flush_timeout_s)
        src = source or self.path or self.url or ""
        self.recording_id = recording_id or str(uuid.uuid5(uuid.NAMESPACE_URL, f"hydrotwin:{src}"))
        self._acts: dict[str, _Actuator] = {}
        # the blueprint lags new actuators until the next flush, and comes at most once every
        # 1 / BLUEPRINT_SHARE times the last one's cost (monotonic time of the next allowed)
        self._blueprint_due = False
        self._blueprint_next = 0.0
        self._buf_t0: float | None = None  # data time of the first output since the last flush
        self.flush_rows = int(flush_rows)
        self._buf_rows = 0  # series rows buffered since the last flush, all actuators
        # the timeline is seconds since the first data (a CAN recording's clock is the epoch)
        self.t_origin: float | None = None
        if eff_tol is None:
            from hydrotwin.twin.envelope import EnvelopeConfig

            eff_tol = EnvelopeConfig().eff_tol
        self.eff_tol = float(eff_tol)
        self._wall0 = time.monotonic()
        # paced only live (flush_wall_s finite; the module's docstring): the next flush waits
        # 1 / flush_share times the last one's cost
        self.flush_share = flush_share if flush_share and math.isfinite(self.flush_wall_s) else None
        self._flush_gap_s = 0.0
        self._round: deque[_Actuator] = deque()  # a paced flush's actuators still to send
        self._round_cost = 0.0
        self._round_rows = 0
        self._closed = False
        self.outputs = 0
        self.events_logged = 0
        self.dropped_after_close = 0

        self.source = source
        self.rec = self._open(self.path)
        for a in actuators:
            self._actuator(a, send_blueprint=False)
        if self._acts:  # (with none yet, the first actuator's flush sends it)
            self._send_blueprint()

    # -- public API ------------------------------------------------------------------------
    def push(self, out: Output) -> None:
        """Buffer one output (its events are logged at once)."""
        t = self._buffer(out)
        if t is not None:
            self._maybe_flush(t)

    def push_many(self, outs: Iterable[Output]) -> None:
        """Buffer outputs. Paced (live), the flush they make due is then done a slice at a time
        (``FLUSH_SLICE_S`` of actuators' columns a call), so the caller is never held longer."""
        if not self.flush_share:
            for o in outs:
                self.push(o)
            return
        last = None
        for o in outs:
            t = self._buffer(o)
            last = t if t is not None else last
        if last is not None:
            self._maybe_flush(last)
        elif self._round:
            self._flush_slice()

    def _buffer(self, out: Output) -> float | None:
        """Buffer one output's rows; its data time (None if it has none, or the sink is closed)."""
        if self._closed:
            self.dropped_after_close += 1
            return None
        act = self._acts.get(out.actuator) or self._actuator(out.actuator)
        self.outputs += 1
        if out.events:
            self.log_events(out.events)
        t = out.block.t_s
        if not math.isfinite(t):
            return None
        if self.t_origin is None:
            self.t_origin = float(math.floor(t))
        t_rel = t - self.t_origin
        # _new_slot written out (every output passes here): a new slot of 1/hz of data time
        keep_series = self.full_rate
        if not keep_series:
            slot = math.floor(t * self.series_hz + 1e-9)
            if slot != act.series_slot:
                act.series_slot, keep_series = slot, True
        slot = math.floor(t * self.spatial_hz + 1e-9)
        keep_spatial = slot != act.spatial_slot
        if keep_spatial:
            act.spatial_slot = slot
        if keep_series or keep_spatial:
            row, extra = derived_row(out, act.params, self.eff_tol)
            if keep_series:
                act.t.append(t_rel)
                act.rows.append(row)
                self._buf_rows += 1
            if keep_spatial:
                self._buffer_spatial(act, t_rel, out, extra)
        if self._buf_t0 is None:
            self._buf_t0 = t
        return t

    def _maybe_flush(self, t: float) -> None:
        """Flush if due at data time ``t``: every actuator at once, or paced, a round of slices
        (``flush_rows`` then begins one whatever the gap: flushed at once, 100 actuators' 6,000
        rows held the worker 1-2 s, and the gap after it outlasted the next 6,000)."""
        if self._round:
            self._flush_slice()
            return
        since = time.monotonic() - self._wall0  # (the gap is 0 unpaced)
        if not (self._buf_rows >= self.flush_rows
                or ((t - self._buf_t0 >= self.flush_span_s or since >= self.flush_wall_s)
                    and since >= self._flush_gap_s)):
            return
        if not self.flush_share:
            self.flush()
            return
        self._blueprint_if_due()
        self._round.extend(self._acts.values())
        self._round_cost = 0.0
        self._round_rows = self._buf_rows  # what the round sends (rows come on meanwhile)
        self._flush_slice()

    def _flush_slice(self) -> None:
        """Flush the round's next actuators for up to ``FLUSH_SLICE_S``; the round's end sets
        the gap to the next (its cost / flush_share) and may start the next segment."""
        t0 = time.monotonic()
        while self._round:
            self._flush_actuator(self._round.popleft())
            if time.monotonic() - t0 >= FLUSH_SLICE_S:
                break
        self._round_cost += time.monotonic() - t0
        if not self._round:
            self._flushed(self._round_cost, self._round_rows, rotate=True)

    def _flushed(self, cost_s: float, rows: int, rotate: bool) -> None:
        """After a flush (or a paced round) that took ``cost_s`` and sent ``rows``: the buffer's
        counts, the gap to the next flush, and the next segment if this one is full."""
        self._buf_t0 = None
        self._buf_rows = max(0, self._buf_rows - rows)
        self._wall0 = time.monotonic()
        if self.flush_share:
            self._flush_gap_s = cost_s / self.flush_share
        if rotate and self.rotate_chunks and self._chunks >= self.rotate_chunks:
            self._rotate()

    def _blueprint_if_due(self, force: bool = False) -> None:
        """The blueprint, if actuators came since the last one and (unless ``force``) its
        rate allows it."""
        if self._blueprint_due and (force or time.monotonic() >= self._blueprint_next):
            self._send_blueprint()

    def log_events(self, events: Iterable[Event]) -> None:
        """Log events as TextLog rows under the actuator's ``events`` entity, now."""
        if self._closed:
            return
        for ev in events:
            act = self._actuator(ev.actuator)
            text = f"{ev.kind} {ev.state}"
            if ev.sensor:
                text += f" ({ev.sensor})"
            text += f": {ev.message}"
            if math.isfinite(ev.t):
                if self.t_origin is None:
                    self.t_origin = float(math.floor(ev.t))
                self.rec.set_time(TIMELINE, duration=float(ev.t) - self.t_origin)
            self.rec.log(f"{act.root}/events", rr.TextLog(text, level=event_level(ev)))
            # a marker per event in the alarms plot: click it to jump the time cursor there
            ent = f"{act.root}/alarms/{rr.escape_entity_path_part(ev.kind)}"
            if ev.kind not in act.alarm_kinds:
                act.alarm_kinds.add(ev.kind)
                colour = _KIND_COLOURS[len(act.alarm_kinds) % len(_KIND_COLOURS)]
                self.rec.log(ent, rr.SeriesPoints(names=ev.kind, colors=[colour], markers="diamond",
                                                  marker_sizes=6.0), static=True)
            level = 0.0 if ev.state == "cleared" else ALARM_LEVEL.get(ev.severity, 1.0)
            self.rec.log(ent, rr.Scalars(level))
            self.events_logged += 1
            self._chunks += 2  # at most one chunk a row (Rerun batches rows)

    def flush(self, rotate: bool = True) -> None:
        """Send the buffered series and 3-D rows as columns (then start the next segment if
        this one holds ``rotate_chunks``)."""
        t0 = time.monotonic()
        self._blueprint_if_due()
        self._round.clear()  # (a paced round's rest goes now)
        for act in list(self._acts.values()):
            self._flush_actuator(act)
        self._flushed(time.monotonic() - t0, self._buf_rows, rotate)

    def close(self) -> None:
        """Flush, finish the file / stream and disconnect. Safe to call twice or from a handler."""
        if self._closed:
            return
        self._closed = True
        try:
            self._blueprint_if_due(force=True)  # the last actuators' tabs, whatever the rate
            self.flush(rotate=False)
        finally:
            self._finish(self.rec)

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> RerunDashboard:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- internals -------------------------------------------------------------------------
    @staticmethod
    def _new_slot(act: _Actuator, attr: str, t: float, hz: float) -> bool:
        slot = math.floor(t * hz + 1e-9)
        if slot != getattr(act, attr):
            setattr(act, attr, slot)
            return True
        return False

    def _actuator(self, name: str, send_blueprint: bool = True) -> _Actuator:
        act = self._acts.get(name)
        if act is None:
            act = _Actuator(name, actuator_root(name), self.params_for.get(name, self.params))
            act.trail = deque(maxlen=max(2, self.trail_points))
            self._acts[name] = act
            self._log_static(act)
            # one blueprint with every actuator that has come, at the next flush (a viewer's
            # within flush_wall_s, 0.5 s): a blueprint of n tabs costs about 4 ms a tab, and
            # sent at each new actuator, 100 joining a viewer at once took 27 s of CPU, the
            # data behind them waiting (a 10-actuator replay's file had ten)
            self._blueprint_due = self._blueprint_due or send_blueprint
        return act

    def _open(self, path: str | None) -> rr.RecordingStream:
        rec = rr.RecordingStream(application_id=APPLICATION_ID, recording_id=self.recording_id,
                                 send_properties=False)
        rec.set_log_time_enabled(False)
        rec.set_log_tick_enabled(False)
        if path is not None:
            rec.save(path)
        else:
            rec.connect_grpc(self.url)
        if self.source:
            rec.send_recording_name(str(self.source))
        return rec

    def _finish(self, rec: rr.RecordingStream) -> None:
        try:
            rec.flush(timeout_sec=self.flush_timeout_s)
        except Exception:  # noqa: BLE001 - a dead viewer must not hang or crash shutdown
            pass
        rec.disconnect()

    def _rotate(self) -> None:
        """Finish this segment (Rerun writes its footer and frees the chunk metadata) and go on
        in the next, with the static scene and the blueprint again."""
        from hydrotwin.adapters.recording_base import segment_path

        self._finish(self.rec)
        path = str(segment_path(self.path, len(self.segments), ".rrd"))
        self.segments.append(path)
        self.rec = self._open(path)
        self._chunks = 0
        for act in self._acts.values():
            self._log_static(act)
        self._send_blueprint()

    def _send_blueprint(self) -> None:
        t0 = time.monotonic()
        self._blueprint_due = False
        bp = dashboard([(a.name, a.root) for a in self._acts.values()])
        self.rec.send_blueprint(bp, make_active=True, make_default=True)
        # actuators that keep joining one by one get a blueprint at most this often: each costs
        # more than the last, and together they stay BLUEPRINT_SHARE of the sink's time
        now = time.monotonic()
        self._blueprint_next = now + (now - t0) / BLUEPRINT_SHARE

    def _log_static(self, act: _Actuator) -> None:
        rec, root = self.rec, act.root
        for path, style in _series_styles():
            rec.log(f"{root}/{path}", style, static=True)
        act.alarm_kinds.clear()  # a new segment logs the alarm styles again
        verts, tris, colors, _ = efficiency_mesh(act.params)
        rec.log(f"{root}/map/surface", rr.Mesh3D(vertex_positions=verts, triangle_indices=tris,
                                                 vertex_colors=colors), static=True)
        z_top = MAP_Z_SCALE * (0.95 - MAP_ETA_BASE)
        rec.log(f"{root}/map/axes", rr.Arrows3D(
            origins=[[0, 0, 0]] * 3, vectors=[[1.1, 0, 0], [0, 1.1, 0], [0, 0, z_top]],
            colors=[[220, 220, 220]] * 3,
            labels=[f"p_pump {MAP_P_BAR[0]:.0f}-{MAP_P_BAR[1]:.0f} bar",
                    f"T_oil {MAP_T_C[0]:.0f}-{MAP_T_C[1]:.0f} C",
                    f"eta_o {MAP_ETA_BASE:.2f}-0.95"]), static=True)
        cyl = act.params.cylinder
        head = 0.03
        r_b = cyl.bore_m / 2.0
        rec.log(f"{root}/cylinder/barrel", rr.Cylinders3D(
            lengths=[cyl.stroke_m + head], radii=[r_b * 1.25],
            centers=[[0, 0, (cyl.stroke_m + head) / 2.0]], colors=[[170, 170, 190, 90]],
            fill_mode=rr.components.FillMode.TransparentFillMajorWireframe,
            labels=[f"barrel {cyl.bore_m * 1e3:.0f} mm x {cyl.stroke_m * 1e3:.0f} mm"]),
            static=True)
        rod_len = cyl.stroke_m + 0.1
        rec.log(f"{root}/cylinder/piston/head", rr.Cylinders3D(
            lengths=[head], radii=[r_b], centers=[[0, 0, head / 2.0]], colors=[[220, 140, 40]],
            fill_mode=rr.components.FillMode.Solid), static=True)
        rec.log(f"{root}/cylinder/piston/rod", rr.Cylinders3D(
            lengths=[rod_len], radii=[cyl.rod_m / 2.0], centers=[[0, 0, head + rod_len / 2.0]],
            colors=[[200, 200, 210]], fill_mode=rr.components.FillMode.Solid), static=True)
        rec.log(f"{root}/cylinder/piston/load", rr.Boxes3D(
            half_sizes=[[0.12, 0.12, 0.05]], centers=[[0, 0, head + rod_len + 0.05]],
            fill_mode=rr.components.FillMode.Solid, labels=["payload"]), static=True)

    def _buffer_spatial(self, act: _Actuator, t: float, out: Output, extra: dict) -> None:
        x = extra["x_m"]
        if math.isfinite(x):
            act.sp_t.append(t)
            act.sp_x.append(float(x))
            f = out.flags
            if f & (FLAG_BITS["leakage"] | FLAG_BITS["efficiency"]):
                rgb = _RED
            elif f:
                rgb = _ORANGE
            else:
                rgb = _GREEN
            act.sp_load_rgb.append(rgb)
        if extra["op"] is not None:
            act.sp_op.append((t, extra["op"]))
        if extra["losses"] is not None and self._new_slot(act, "bars_slot", t, self.bars_hz):
            act.sp_loss.append((t, extra["losses"]))

    def _send(self, *args, **kwargs) -> None:
        self.rec.send_columns(*args, **kwargs)
        self._chunks += 1

    def _flush_actuator(self, act: _Actuator) -> None:
        rec, root = self.rec, act.root
        if act.rows:
            t = np.asarray(act.t)
            data = np.asarray(act.rows, dtype=float)
            act.t, act.rows = [], []
            fill_map_columns(data, act.params)
            every_row = rr.TimeColumn(TIMELINE, duration=t)  # most series have every row
            for j, (path, *_rest) in enumerate(SERIES):
                col = data[:, j]
                ok = np.isfinite(col)
                if ok.all():
                    times = every_row
                elif ok.any():
                    times, col = rr.TimeColumn(TIMELINE, duration=t[ok]), col[ok]
                else:
                    continue
                self._send(f"{root}/{path}", indexes=[times], columns=rr.Scalars.columns(scalars=col))
        if act.sp_t:
            t = np.asarray(act.sp_t)
            z = np.asarray(act.sp_x)
            trans = np.stack([np.zeros_like(z), np.zeros_like(z), z], axis=1)
            self._send(f"{root}/cylinder/piston", indexes=[rr.TimeColumn(TIMELINE, duration=t)],
                       columns=rr.Transform3D.columns(translation=trans))
            self._send(f"{root}/cylinder/piston/load",
                       indexes=[rr.TimeColumn(TIMELINE, duration=t)],
                       columns=rr.Boxes3D.columns(colors=np.asarray(act.sp_load_rgb, np.uint8)))
            act.sp_t, act.sp_x, act.sp_load_rgb = [], [], []
        if act.sp_op:
            t = np.array([a for a, _ in act.sp_op])
            op = np.array([b for _, b in act.sp_op])
            pts = map_xyz(op[:, 0], op[:, 1], op[:, 2])
            self._send(f"{root}/map/operating_point",
                       indexes=[rr.TimeColumn(TIMELINE, duration=t)],
                       columns=rr.Points3D.columns(positions=pts, radii=np.full(len(t), 0.025),
                                                   colors=np.tile([255, 255, 255], (len(t), 1)).astype(np.uint8)))
            strips = []
            for p in pts:
                act.trail.append(p)
                strips.append(np.asarray(act.trail))
            self._send(f"{root}/map/trail", indexes=[rr.TimeColumn(TIMELINE, duration=t)],
                       columns=rr.LineStrips3D.columns(strips=strips).partition([1] * len(t)))
            act.sp_op = []
        for ti, losses in act.sp_loss:
            rec.set_time(TIMELINE, duration=ti)
            rec.log(f"{root}/losses/bars", rr.BarChart(np.asarray(losses, dtype=float),
                                                       color=[230, 120, 60]))
            self._chunks += 1
        act.sp_loss = []
