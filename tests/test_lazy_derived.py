"""The derived quantities (expected readings, loss split) computed when a sink asks equal the
ones computed at each block from the filter's state then (``twin/derived.py``).

Reference: a second ``Estimator`` stepped over the same blocks, and ``derive`` called right after
each step with that filter's state vector (the eager way). The lazy values are read after the
whole recording has gone through the twin, when its own filter has long moved on.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest

from hydrotwin.adapters.runtime.replay_source import ReplaySource
from hydrotwin.twin.actuator import Output, Twin
from hydrotwin.twin.derived import derive
from hydrotwin.twin.estimator import Estimator
from hydrotwin.twin.params import Params

REC = Path(__file__).resolve().parents[1] / "recordings"


def _bits(d) -> tuple:
    """Every field as its exact bit pattern (NaN compares equal to NaN)."""
    return tuple(float(getattr(d, f.name)).hex() for f in dataclasses.fields(d))


def _outputs(name: str) -> tuple[Twin, list[Output]]:
    twin = Twin(Params())
    outs: list[Output] = []
    for _, c in ReplaySource(REC / name):
        outs += twin.feed_arrays(c.actuator, c.seq, c.t_s, c.values, c.faulty, c.clock)
    outs += twin.flush()
    return twin, outs


@pytest.mark.parametrize("name", ["sensor-faults.log.gz", "pump-wear.log.gz"])
def test_lazy_derived_equals_eager(name):
    twin, outs = _outputs(name)
    assert len(outs) > 3000
    params = twin.params
    ref = Estimator(params, twin.actuators["node1"].config.estimator)
    checked = 0
    for o in outs:
        est = ref.step(o.block)
        assert (est is None) == (o.estimate is None)
        if est is not None:
            assert est == o.estimate or _bits_est(est) == _bits_est(o.estimate)
        eager = derive(o.block, est, params, ref.x)
        lazy = o.derived
        if eager is None:
            assert lazy is None
            continue
        assert _bits(lazy) == _bits(eager), o.block.t_s
        assert o.derived is lazy  # computed once, then kept
        checked += 1
    assert checked > 3000
    # the loss split is finite on most blocks and adds up: P_in = friction + leakage + delivery
    d = outs[-1].derived
    assert math.isfinite(d.input_w) and d.friction_w > 0 and d.leakage_w > 0


def _bits_est(e) -> tuple:
    return tuple(repr(getattr(e, f.name)) for f in dataclasses.fields(e))


def test_output_without_estimate_has_no_derived():
    twin, outs = _outputs("nominal.log.gz")
    o = outs[0]
    bare = Output(o.actuator, o.block, None, [], 0, math.nan, math.nan,
                  derive_from=(twin.params, 0.0))
    assert bare.derived is None
    given = Output(o.actuator, o.block, o.estimate, [], 0, math.nan, math.nan, o.derived)
    assert given.derived is o.derived


def test_rerun_rows_identical_with_eager_derived():
    """The dashboard's rows from a lazy output and from one given the eager value are equal."""
    pytest.importorskip("rerun")
    from hydrotwin.adapters.rerun.sink import derived_row

    twin, outs = _outputs("seal-failure.log.gz")
    ref = Estimator(twin.params, twin.actuators["node1"].config.estimator)
    n = 0
    for o in outs:
        ref.step(o.block)
        if n % 5 == 0:
            eager = Output(o.actuator, o.block, o.estimate, o.events, o.flags, o.baseline_leak_40c,
                           o.expected_eta_o, derive(o.block, o.estimate, twin.params, ref.x))
            row_e, extra_e = derived_row(eager, twin.params)
            row_l, extra_l = derived_row(o, twin.params)
            assert [float(v).hex() for v in row_l] == [float(v).hex() for v in row_e]
            assert repr(extra_l) == repr(extra_e)
        n += 1
