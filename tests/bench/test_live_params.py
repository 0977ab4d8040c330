"""bench.live_params: bounds, refusal states, ramps, the [live] table and params.csv."""

from __future__ import annotations

import csv
import math
from types import SimpleNamespace

import pytest

from bench.config import load_config
from bench.live_params import (
    LiveParams,
    LiveParamSpec,
    OffsetReference,
    _Ramp,
    smoothstep7,
    specs_from_table,
)
from dbc.enums import ControllerState, ParamResult
from rac_core.arc import ArcGains

S, P = ControllerState, ParamResult
SPECS = (LiveParamSpec("gain.k1", 50.0, 200.0, 0.5), LiveParamSpec("ref.offset", -0.02, 0.02, 1.0))


def _step() -> SimpleNamespace:
    return SimpleNamespace(controller=SimpleNamespace(gains=ArcGains(k1=100.0)),
                           reference=lambda t: (0.0, 0.0, 0.0, 0.0))


def _live() -> LiveParams:
    return LiveParams(SPECS, {"gain.k1": 100.0, "ref.offset": 0.0})


def _decide(live, state, step, i, value, k=1, t=0.0, verdict=P.ACCEPTED):
    live.request((verdict, i, value))
    return live.tick(k, t, state, step)


@pytest.mark.parametrize(("state", "value", "result"), [
    (S.RUNNING, 150.0, P.ACCEPTED), (S.READY, 150.0, P.ACCEPTED),
    (S.RUNNING, 200.0, P.ACCEPTED), (S.RUNNING, 200.01, P.OUT_OF_BOUNDS),
    (S.RUNNING, 49.0, P.OUT_OF_BOUNDS), (S.RUNNING, math.nan, P.NOT_FINITE),
    (S.INIT, 150.0, P.WRONG_STATE), (S.ARMED, 150.0, P.WRONG_STATE),
    (S.SAFE, 150.0, P.WRONG_STATE), (S.FAULT, 150.0, P.WRONG_STATE),
    (S.STOPPING, 150.0, P.WRONG_STATE),
])
def test_decisions_by_state_and_bounds(state, value, result) -> None:
    live, step = _live(), _step()
    [(i, got, after)] = _decide(live, state, step, 0, value)
    assert (i, got) == (0, result)
    assert after == (value if result is P.ACCEPTED else 100.0)
    assert live.log[-1][2:6] == (state.name, "gain.k1", value, result.name) or math.isnan(value)


def test_an_unauthenticated_request_stays_refused_and_an_unknown_index_is_named() -> None:
    live, step = _live(), _step()
    assert _decide(live, S.RUNNING, step, 0, 150.0, verdict=P.AUTH_ERROR)[0][1] is P.AUTH_ERROR
    assert _decide(live, S.RUNNING, step, 9, 1.0)[0][1] is P.UNKNOWN_PARAM
    assert live.log[-1][3] == "#9"
    assert step.controller.gains.k1 == 100.0


def test_a_gain_the_controller_lacks_is_unknown() -> None:
    live = LiveParams((LiveParamSpec("gain.kp", 0.0, 1e4),), {})
    assert _decide(live, S.RUNNING, _step(), 0, 10.0)[0][1] is P.UNKNOWN_PARAM


def test_a_gain_ramps_linearly_while_running() -> None:
    live, step = _live(), _step()
    _decide(live, S.RUNNING, step, 0, 200.0, t=1.0)
    assert live.busy
    for t, want in ((1.25, 150.0), (1.5, 200.0)):
        live.tick(0, t, S.RUNNING, step)
        assert step.controller.gains.k1 == pytest.approx(want)
    assert not live.busy


def test_ready_keeps_the_value_for_the_next_run() -> None:
    live, step = _live(), _step()
    _decide(live, S.READY, None, 0, 75.0)
    _decide(live, S.READY, None, 1, 0.01)
    live.attach(step, t=2.0)
    assert step.controller.gains.k1 == 75.0
    assert isinstance(step.reference, OffsetReference)
    assert step.reference(2.0) == (0.0, 0.0, 0.0, 0.0)  # the offset ramps in from 0
    assert step.reference(3.0)[0] == pytest.approx(0.01)


def test_smoothstep7_is_c3_at_its_ends_and_its_derivatives_are_right() -> None:
    assert smoothstep7(0.0) == (0.0, 0.0, 0.0, 0.0) and smoothstep7(1.0) == (1.0, 0.0, 0.0, 0.0)
    for tau in (1e-9, 1 - 1e-9):
        assert all(abs(x) < 1e-6 for x in smoothstep7(tau)[1:])
    h = 1e-6
    for tau in (0.2, 0.5, 0.8):
        for n in range(3):
            num = (smoothstep7(tau + h)[n] - smoothstep7(tau - h)[n]) / (2 * h)
            assert num == pytest.approx(smoothstep7(tau)[n + 1], rel=1e-5, abs=1e-5)


def test_offset_ramp_derivatives_scale_with_its_time() -> None:
    r = _Ramp(0.0, 0.002, 1.0, 0.5)
    y, v, _, _ = r.smooth(1.25)
    assert y == pytest.approx(0.001) and v == pytest.approx(0.002 * smoothstep7(0.5)[1] / 0.5)


def test_the_default_table_and_bad_tables() -> None:
    names = [s.name for s in load_config().live]
    assert names == sorted(names) and "gain.k1" in names and "ref.offset" in names
    assert specs_from_table({"gain": {"k1": {"min": 1, "max": 2}}})[0].name == "gain.k1"
    for bad in ({"gain": {"k1": {"min": 2, "max": 1}}}, {"gain": {"k1": {"max": 1}}},
                {"speed": {"min": 0, "max": 1}}, {"gain": {"k1": {"min": 0, "max": 1,
                                                                   "ramp_s": -1}}}):
        with pytest.raises(ValueError):
            specs_from_table(bad)


def test_params_csv_has_every_decision(tmp_path) -> None:
    live, step = _live(), _step()
    _decide(live, S.RUNNING, step, 0, 150.0, k=7, t=0.007)
    _decide(live, S.SAFE, step, 0, 160.0, k=9, t=0.009)
    rows = list(csv.DictReader(live.write(tmp_path).open()))
    assert [(r["tick"], r["state"], r["result"], r["value"]) for r in rows] == [
        ("7", "RUNNING", "ACCEPTED", "150.0"), ("9", "SAFE", "WRONG_STATE", "150.0")]
