"""The paper's Figs. 2-4 redrawn: produced headless, and their data equal the report's numbers."""

from __future__ import annotations

import math
import os
import struct
import subprocess
import sys

import numpy as np
import pytest
from scipy.interpolate import RegularGridInterpolator

from hydrotwin.twin import figures_data as fd
from hydrotwin.twin.params import Params
from hydrotwin.twin.report import report_rows

P = Params()
ROWS = {r.key: r for r in report_rows(P)}


def _png_size(path) -> tuple[int, int]:
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", head[16:24])


def test_report_figures_headless(tmp_path):
    """``hydrotwin report --figures`` in a process with no display: three PNGs, each at least
    1000 x 600 px, and the Agg backend (never a window)."""
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "MPLBACKEND")}
    code = ("import sys, matplotlib; from hydrotwin.adapters.cli.main import main; "
            "rc = main(['report', '--figures', sys.argv[1]]); "
            "print('BACKEND', matplotlib.get_backend()); sys.exit(rc)")
    r = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True,
                       env=env, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "BACKEND Agg" in r.stdout
    files = sorted(tmp_path.glob("*.png"))
    assert [f.name.split("-")[0] for f in files] == ["fig2", "fig3", "fig4"]
    for f in files:
        w, h = _png_size(f)
        assert w >= 1000 and h >= 600, (f.name, w, h)
        assert f.stat().st_size > 30_000  # drawn, not blank


def test_svg_format(tmp_path):
    from hydrotwin.adapters.figures import write_figures

    paths = write_figures(tmp_path, P, "svg")
    assert len(paths) == 3
    for p in paths:
        assert p.suffix == ".svg" and p.read_text(encoding="utf-8").lstrip().startswith("<?xml")


def test_fig2_data_match_the_report():
    s = fd.surface(P)
    interp = RegularGridInterpolator((s.p_bar, s.t_c), s.eta_o)
    # grid points at 180 and 200 bar / 40, 50, 65 C exist exactly (2 bar, 1 C steps)
    for key, p_bar, t_c in (("overall_efficiency", 180, 40), ("map_efficiency_50c", 180, 50),
                            ("map_efficiency_65c", 180, 65), ("map_efficiency_200bar", 200, 40)):
        assert float(interp([p_bar, t_c])[0]) == pytest.approx(ROWS[key].value, rel=1e-12), key
    lit = RegularGridInterpolator((s.p_bar, s.t_c), s.eta_o_literal)
    assert float(lit([180, 40])[0]) == pytest.approx(ROWS["map_efficiency_literal"].value, rel=1e-12)
    assert s.design_eta_o == pytest.approx(0.8184, abs=5e-5)
    # the claims that fail (NOTES.md): no peak at the design point, about -0.2 points/C, not flatter
    assert (s.peak_p_bar, s.peak_t_c) != (180.0, 40.0) and s.peak_eta_o > s.design_eta_o
    assert s.peak_p_bar == s.p_bar[0]  # the surface falls with pressure everywhere
    assert s.slope_pts_per_c == pytest.approx(-0.2, abs=0.02)
    assert s.slope_below_150 <= s.slope_above_150 * 1.01
    # slope from the report's own rows: 40 -> 50 C at 180 bar
    assert (ROWS["map_efficiency_50c"].value - ROWS["overall_efficiency"].value) * 10 == \
        pytest.approx(s.slope_pts_per_c, rel=0.1)


def test_fig3_paper_step_matches_the_report():
    st = fd.paper_step(P)
    assert st.zeta == pytest.approx(ROWS["damping_ratio"].value, rel=1e-12)
    assert st.zeta == pytest.approx(0.0077, abs=2e-4)
    # overshoot of the simulated trace against the analytic second-order value with the leakage
    # damping (the leakage term adds a zero, so agreement to about a point)
    z = st.zeta_leak
    analytic = 100 * math.exp(-z * math.pi / math.sqrt(1 - z * z))
    assert st.overshoot_pct == pytest.approx(analytic, abs=1.5)
    assert st.overshoot_pct == pytest.approx(96, abs=1.5)
    assert st.p_min_bar == pytest.approx(-39, abs=2) and st.p_max_bar == pytest.approx(78, abs=2)
    assert st.cavitating_s > 0.05  # the model goes below the vapour pressure: cavitation
    # the oscillation's period is 2 pi / omega_d
    v = st.v_m_per_s - st.v_steady_m_per_s
    up = np.flatnonzero((v[:-1] < 0) & (v[1:] >= 0))
    period = float(np.median(np.diff(st.t_s[up])))
    assert period == pytest.approx(2 * math.pi / (st.omega_n * math.sqrt(1 - z * z)), rel=0.01)
    assert st.v_steady_m_per_s == pytest.approx(ROWS["velocity_m_per_s"].value, rel=0.005)


def test_fig3_real_circuit_is_smooth():
    from hydrotwin.adapters.figures import real_circuit_run

    real = fd.real_response(real_circuit_run(P))
    assert real.overshoot_pct < 3.0  # NOTES.md: +1.9 % at most with the 150 ms ramp
    assert real.settle_2pct_s < 0.5
    assert real.v_steady_m_per_s == pytest.approx(0.2637, rel=0.01)
    assert real.q_relief_lpm.max() > 20  # the relief passes the flow while the valve opens


def test_fig4_losses_match_the_report():
    ld = fd.losses(P)
    kw = dict(zip(ld.names, ld.kw))
    assert kw["pump friction"] == pytest.approx(ROWS["friction_loss_kW"].value, rel=1e-12)
    assert kw["pump leakage"] == pytest.approx(ROWS["leakage_loss_kW"].value, rel=1e-12)
    assert kw["valve throttling"] == pytest.approx(ROWS["throttling_loss_kW"].value, rel=1e-12)
    assert ld.input_kw == pytest.approx(ROWS["input_power_kW"].value, rel=1e-12)
    assert sum(ld.kw) == pytest.approx(ld.input_kw, rel=1e-9)
    assert kw["useful (m g v)"] / ld.input_kw == pytest.approx(ROWS["system_efficiency"].value, rel=1e-12)
    paper = dict(zip(ld.paper_names, ld.paper_kw))
    assert paper["friction"] == ROWS["friction_loss_kW"].paper
    assert paper["leakage"] == ROWS["leakage_loss_kW"].paper
