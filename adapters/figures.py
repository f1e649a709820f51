"""The paper's Figs. 2-4 redrawn from our physics, as PNG or SVG files (matplotlib, Agg backend:
never a window). The data are ``hydrotwin.twin.figures_data``'s; this module only draws, and
runs the plant for the real circuit's half of Fig. 3.

    write_figures(out_dir, params, fmt="png") -> [paths]
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # before pyplot: files only, never a window

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from hydrotwin.twin import figures_data as fd  # noqa: E402
from hydrotwin.twin.params import Params  # noqa: E402

# 13 x 6.5 in at 100 dpi: 1300 x 650 px, over the 1000 x 600 minimum
FIGSIZE = (13.0, 6.5)
DPI = 100
NAMES = {"fig2": "fig2-efficiency-surface", "fig3": "fig3-step-response", "fig4": "fig4-loss-breakdown"}


def real_circuit_run(params: Params, duration_s: float = 2.0) -> dict:
    """The plant opening the valve from rest with the default 150 ms ramp (relief at 180 bar)."""
    from hydrotwin.twin.plant.scenario import steady
    from hydrotwin.twin.plant.simulator import simulate

    return simulate(params, steady("step", valve_cmd=1.0, duration_s=duration_s), duration_s)


def _box(ax, text: str, xy=(0.02, 0.02), va="bottom") -> None:
    ax.text(*xy, text, transform=ax.transAxes, fontsize=8.5, va=va, ha="left",
            bbox=dict(boxstyle="round", fc="white", ec="0.6", alpha=0.92))


def draw_fig2(s: fd.SurfaceData):
    fig, axes = plt.subplots(1, 2, figsize=FIGSIZE, dpi=DPI, constrained_layout=True)
    levels = np.arange(0.60, 0.93, 0.01)
    for ax, z, title, dz in ((axes[0], s.eta_o, "offset reading (the default): eta_o, Eqs. (6)-(9)",
                              s.design_eta_o),
                             (axes[1], s.eta_o_literal, "literal reading (Eqs. 8-9 as printed)",
                              s.design_eta_o_literal)):
        cs = ax.contourf(s.t_c, s.p_bar, z, levels=levels, cmap="viridis", extend="both")
        cl = ax.contour(s.t_c, s.p_bar, z, levels=levels[::2], colors="k", linewidths=0.5)
        ax.clabel(cl, fmt=lambda v: f"{100 * v:.0f}", fontsize=7)
        ax.plot([s.design_t_c], [s.design_p_bar], marker="*", ms=16, color="red", mec="white")
        ax.annotate(f"design point 180 bar / 40 C: {100 * dz:.2f} %",
                    (s.design_t_c, s.design_p_bar), xytext=(-8, -18), textcoords="offset points",
                    color="white", fontsize=9, weight="bold", ha="left")
        ax.axhline(150, color="white", ls=":", lw=1)
        ax.set_xlabel("oil temperature [C]")
        ax.set_ylabel("pump pressure [bar]")
        ax.set_title(title, fontsize=11)
        fig.colorbar(cs, ax=ax, label="overall efficiency eta_o", shrink=0.85)
    axes[0].plot([s.peak_t_c], [s.peak_p_bar], marker="^", ms=11, color="orange", mec="k")
    _box(axes[0], "The paper's claims that fail:\n"
         f"- no peak at the design point: highest is {100 * s.peak_eta_o:.1f} % at "
         f"{s.peak_p_bar:.0f} bar / {s.peak_t_c:.0f} C (triangle);\n  the surface falls with P and T\n"
         f"- slope {s.slope_pts_per_c:+.2f} %-points/C at the design point (paper: -0.05)\n"
         f"- not flatter below 150 bar: |d eta_o/dP| {s.slope_below_150:.3f} vs "
         f"{s.slope_above_150:.3f} points/10 bar above", xy=(0.02, 0.98), va="top")
    fig.suptitle("Fig. 2 redrawn: pump efficiency map, 100-220 bar x 20-70 C", fontsize=13)
    return fig


def draw_fig3(st: fd.StepData, real: fd.RealStepData):
    fig, axes = plt.subplots(2, 2, figsize=FIGSIZE, dpi=DPI, sharex="col", constrained_layout=True)
    (av, rv), (ap, rp) = axes
    av.plot(st.t_s, st.v_m_per_s, color="tab:blue", lw=1)
    av.axhline(st.v_steady_m_per_s, color="k", ls="--", lw=0.8)
    av.set_ylabel("piston velocity [m/s]")
    av.set_title(f"as the paper set it up: a {st.flow_m3_per_s:.1e} m3/s flow step into Eqs. (2)+(3)",
                 fontsize=10)
    _box(av, f"omega_n {st.omega_n:.0f} rad/s, zeta {st.zeta:.4f} (B alone; {st.zeta_leak:.3f} with "
         f"leakage), not 0.9\novershoot {st.overshoot_pct:.0f} %, 2 % settling {st.settle_2pct_s:.1f} s "
         "(longer than the stroke)", xy=(0.25, 0.03))
    ap.plot(st.t_s, st.p_bar, color="tab:red", lw=1)
    floor = -0.95
    ap.axhline(floor, color="k", lw=0.8)
    ap.fill_between(st.t_s, st.p_bar, floor, where=st.p_bar < floor, color="tab:purple", alpha=0.9,
                    label="below the vapour pressure: cavitation")
    ap.set_ylabel("chamber pressure [bar gauge]")
    ap.set_xlabel("time [s]")
    ap.legend(loc="upper right", fontsize=8)
    _box(ap, f"swings {st.p_min_bar:.0f} to +{st.p_max_bar:.0f} bar; {1e3 * st.cavitating_s:.0f} ms "
         "below the floor,\nwhere the linear model is not valid", xy=(0.25, 0.03))
    rv.plot(real.t_s, real.v_m_per_s, color="tab:blue", lw=1.2)
    rv.axhline(real.v_steady_m_per_s, color="k", ls="--", lw=0.8)
    rv.set_title("the real circuit (our plant): relief at 180 bar, valve opened over 150 ms",
                 fontsize=10)
    _box(rv, f"overshoot {real.overshoot_pct:+.1f} %, 2 % settling at {real.settle_2pct_s:.2f} s:\n"
         "smooth because of the ramp and the relief,\nnot because of the damping",
         xy=(0.3, 0.35))
    rp.plot(real.t_s, real.p_pump_bar, color="tab:orange", lw=1.2, label="pump line")
    rp.plot(real.t_s, real.p_cyl_bar, color="tab:red", lw=1.2, label="cap chamber")
    rq = rp.twinx()
    rq.plot(real.t_s, real.q_relief_lpm, color="tab:green", lw=1, ls="--", label="relief flow")
    rq.set_ylabel("relief flow [L/min]", color="tab:green")
    rp.set_ylabel("pressure [bar gauge]")
    rp.set_xlabel("time [s]")
    rp.legend(loc="center right", fontsize=8)
    fig.suptitle("Fig. 3 redrawn: step response, the paper's linear model vs the circuit", fontsize=13)
    return fig


def draw_fig4(ld: fd.LossData):
    fig, (ax, bx) = plt.subplots(1, 2, figsize=FIGSIZE, dpi=DPI, constrained_layout=True,
                                 gridspec_kw={"width_ratios": [3, 2]})
    colors = ["tab:red", "tab:blue", "tab:orange", "tab:purple", "tab:gray", "tab:green"]
    y = np.arange(len(ld.names))[::-1]
    ax.barh(y, ld.kw, color=colors)
    for yi, v in zip(y, ld.kw):
        ax.text(v + 0.1, yi, f"{v:.2f} kW ({100 * v / ld.input_kw:.1f} %)", va="center", fontsize=9)
    ax.set_yticks(y, ld.names)
    ax.set_xlabel("power [kW]")
    ax.set_xlim(0, max(ld.kw) * 1.35)
    ax.set_title(f"recomputed at 180 bar / 45 L/min: input {ld.input_kw:.2f} kW", fontsize=11)
    _box(ax, f"pump efficiency {100 * ld.pump_efficiency:.1f} % (the paper's 82 %)\n"
         f"system efficiency m g v / P_in {100 * ld.system_efficiency:.1f} %\n"
         "throttling, which the paper leaves out, is the largest loss;\n"
         "relief 0 while the piston moves (all of P_h at the stroke's end)", xy=(0.35, 0.3))
    ok = dict(zip(ld.paper_names, ld.paper_kw))
    names = list(ok)
    x = np.arange(len(names))
    recomputed = [ld.kw[0], ld.kw[1], ld.input_kw - ld.kw[0] - ld.kw[1]]
    bx.bar(x - 0.2, list(ok.values()), 0.4, label="paper (Table III)", color="0.6")
    bx.bar(x + 0.2, recomputed, 0.4, label="recomputed", color=["tab:red", "tab:blue", "tab:cyan"])
    for xi, (a, b) in enumerate(zip(ok.values(), recomputed)):
        bx.text(xi - 0.2, a + 0.2, f"{a:.2f}", ha="center", fontsize=9)
        bx.text(xi + 0.2, b + 0.2, f"{b:.2f}", ha="center", fontsize=9)
    bx.set_xticks(x, ["friction", "leakage", "P_h (paper's 'useful')"])
    bx.set_ylabel("power [kW]")
    bx.legend(fontsize=9)
    bx.set_title("the paper's split swaps friction and leakage\n(0.42 is a misprint of 0.661)",
                 fontsize=11)
    fig.suptitle("Fig. 4 redrawn: where the design point's input power goes", fontsize=13)
    return fig


def write_figures(out_dir: str | Path, params: Params | None = None, fmt: str = "png") -> list[Path]:
    """Draw Figs. 2-4 into ``out_dir`` (created); returns the files written."""
    if fmt not in ("png", "svg"):
        raise ValueError(f"format must be png or svg, got {fmt!r}")
    p = params or Params()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figs = {
        "fig2": draw_fig2(fd.surface(p)),
        "fig3": draw_fig3(fd.paper_step(p), fd.real_response(real_circuit_run(p))),
        "fig4": draw_fig4(fd.losses(p)),
    }
    paths = []
    for key, fig in figs.items():
        path = out / f"{NAMES[key]}.{fmt}"
        fig.savefig(path, format=fmt, dpi=DPI)
        plt.close(fig)
        paths.append(path)
    return paths
