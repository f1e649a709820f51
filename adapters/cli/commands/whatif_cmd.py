"""``hydrotwin whatif``: the energy a logged run used, where it went, and the same duty cycle on
better circuits (load-sensing pump, lowering-energy accumulator, unloading valve at idle)."""

from __future__ import annotations

import json
import sys

from hydrotwin.adapters.config_files import load_config
from hydrotwin.adapters.errors import DamagedInput, UserError
from hydrotwin.adapters.recording_base import damage_summary
from hydrotwin.adapters.runtime.replay_source import ReplaySource

HELP = "Energy of a logged run and what a load-sensing pump, an accumulator or an unloader would save."


def add_arguments(p) -> None:
    p.add_argument("recording", metavar="RECORDING", help="recording (.log, .asc, .blf, .mf4, .jsonl)")
    p.add_argument("--config", metavar="FILE", help="TOML config: circuit parameters and twin settings")
    p.add_argument("--json", action="store_true", help="print one JSON object (energies in kJ)")
    p.add_argument("--rrd", metavar="FILE", help="Rerun recording of the what-if panel (energy over time)")
    p.add_argument("--node", type=int, action="append", metavar="N",
                   help="CAN node ids to analyse (default: every node seen)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --rrd (default: refuse it)")


def analyse(path: str, config: str | None = None, nodes=None) -> tuple[dict, ReplaySource]:
    """{actuator: WhatIf} of a recording, through the same twin as ``replay``."""
    from hydrotwin.twin.actuator import Twin
    from hydrotwin.twin.whatif import trace_from_outputs, what_if

    params, cfg = load_config(config)
    twin = Twin(params, cfg)
    src = ReplaySource(path, nodes, config=config, twin=twin)  # a machine's [can] map too
    outs: dict[str, list] = {}
    for _t, cols in src:
        for o in twin.feed_arrays(cols.actuator, cols.seq, cols.t_s, cols.values, cols.faulty,
                                  cols.clock):
            outs.setdefault(o.actuator, []).append(o)
    for o in twin.flush():
        outs.setdefault(o.actuator, []).append(o)
    results = {}
    for name, lst in sorted(outs.items()):
        tr = trace_from_outputs(lst)
        if len(tr) >= 2:
            results[name] = what_if(tr, twin.actuator(name).params)
    if not results:
        raise UserError(f"{path}: no actuator with enough data for an energy balance")
    return results, src


def format_text(name: str, doc: dict) -> str:
    lines = [f"{name}: {doc['duration_s']:.1f} s"]

    def kj(x):
        return "-" if x is None else f"{x:,.1f} kJ"

    lines.append(f"  shaft input (torque x speed) {kj(doc['input_energy_kJ'])}")
    lines.append(f"  useful lifting work          {kj(doc['useful_work_kJ'])}")
    for k, v in doc["losses"].items():
        lines.append(f"  {k.replace('_', ' '):<28} {kj(v)}")
    if doc["balance_closure_pct"] is not None:
        lines.append(f"  unaccounted                  {kj(doc['unaccounted_kJ'])} "
                     f"({doc['balance_closure_pct']:.2f} % of the input)")
    lines.append(f"  lowering (load to tank)      {kj(doc['lowering_energy_kJ'])}")
    lines.append("  alternatives on the same duty cycle:")
    for a in doc["alternatives"]:
        sv = "-" if a["saving_pct"] is None else f"{a['saving_pct']:.1f} %"
        lines.append(f"    {a['name']:<40} {kj(a['input_energy_kJ']):>14}  saving {sv}")
        lines.append(f"      assumes: {a['assumptions']}")
    return "\n".join(lines)


def log_rrd(path: str, results: dict, source: str) -> None:
    """The what-if panel: energy over time of the recording and each alternative."""
    import os

    os.environ.setdefault("RERUN_ANALYTICS", "0")
    import rerun as rr
    import rerun.blueprint as rrb

    from hydrotwin.adapters.rerun.blueprint import TIMELINE, whatif_view
    from hydrotwin.adapters.rerun.sink import APPLICATION_ID, actuator_root

    rec = rr.RecordingStream(application_id=APPLICATION_ID, recording_id=f"whatif:{source}",
                             send_properties=False)
    rec.set_log_time_enabled(False)
    rec.set_log_tick_enabled(False)
    rec.save(path)
    views = []
    colours = [(80, 160, 255), (90, 200, 90), (255, 160, 40), (190, 120, 255)]
    for name, wi in results.items():
        root = f"{actuator_root(name)}/whatif"
        t = wi.t_s - wi.t_s[0]
        for (label, kj), c in zip(wi.cumulative_kj().items(), colours):
            ent = f"{root}/{rr.escape_entity_path_part(label)}"
            rec.log(ent, rr.SeriesLines(names=f"{label} [kJ]", colors=[c], widths=2.0), static=True)
            rec.send_columns(ent, indexes=[rr.TimeColumn(TIMELINE, duration=t)],
                             columns=rr.Scalars.columns(scalars=kj))
        views.append(whatif_view(root, name))
    rec.send_blueprint(rrb.Blueprint(rrb.Tabs(*views) if len(views) > 1 else views[0],
                                     auto_layout=False, auto_views=False),
                       make_active=True, make_default=True)
    rec.flush()
    rec.disconnect()


def run(args) -> int:
    from hydrotwin.adapters.cli.twin_options import check_twin_args

    check_twin_args(args)  # --node 1..127; --rrd refused if it exists, unless --overwrite
    results, src = analyse(args.recording, args.config, args.node)
    docs = {name: wi.as_dict() for name, wi in results.items()}
    for name, d in docs.items():
        if d["missing"]:
            what = ", ".join(d["missing"])
            print(f"hydrotwin whatif: {args.recording}: {name}: no {what} in the recording: the shaft "
                  "input, the pump's losses and the savings against the run are not computed",
                  file=sys.stderr)
    if args.json:
        one = next(iter(docs.values())) if len(docs) == 1 else None
        print(json.dumps(one if one is not None else {"actuators": docs}, indent=1))
    else:
        print("\n\n".join(format_text(n, d) for n, d in docs.items()))
    if args.rrd:
        log_rrd(args.rrd, results, str(args.recording))
    if src.damage:
        raise DamagedInput(f"{args.recording}: damaged: {damage_summary(src.damage)} (the rest was processed)")
    return 0
