"""Delay compensation: which commands act when, and the prediction through the design model."""

import math

import pytest

from rac_core.model import CylinderModel
from rac_core.predictor import CommandTimeline, StatePredictor
from sim_bus.plant import make_plant

DT = 1e-3


def test_the_valve_takes_the_newest_command_that_has_arrived() -> None:
    tl = CommandTimeline(DT, latency_s=50e-6)
    assert tl.applied(0.0) == 0.0  # nothing sent yet: 0 V
    tl.sent(0.3e-3, 1.0)
    tl.sent(1.3e-3, 2.0)
    assert tl.applied(1e-3) == 1.0
    assert tl.applied(2e-3) == 2.0


def test_horizon_counts_the_ticks_until_a_new_command_acts() -> None:
    tl = CommandTimeline(DT, latency_s=50e-6)
    tl.sent(-0.7e-3, 1.0)  # acting from t = 0
    # on time: computed 0.3 ms after the sample at 0 -> acts at 1 ms; u = 1 acts meanwhile
    assert tl.horizon(0.0, 0.3e-3, 0) == [1.0]
    # late: computed 1.3 ms after the sample -> acts at 2 ms
    assert tl.horizon(0.0, 1.3e-3, 0) == [1.0, 1.0]
    # offline (no latency, computed at the sample): acts at once
    assert CommandTimeline(DT).horizon(0.0, 0.0, 0) == []
    # valve lag: one more tick, on the command before
    assert tl.horizon(1e-3, 1.3e-3, 1) == [1.0, 1.0]


def test_no_commands_is_the_identity() -> None:
    pred = StatePredictor(CylinderModel(), DT)
    x, p = (0.01, 0.02, 0.3), (40e5, 30e5, 70e5, 1e5)
    assert pred.predict(x, p, [], 2.545e-7, 1.7e9, 400.0) == (x, p)


@pytest.mark.parametrize(
    ("substeps", "dy", "dv_rel", "dp"),
    [
        (2, 1e-8, 1e-3, 100.0),  # 0.01 um, 0.1 %, 0.001 bar
        # the default: a tenth of the sensors' 1 um; 0.5 % of v in this transient 20 ms after
        # a step from rest (seen: 0.2 %), which in closed loop tracks as 2 sub-steps do
        # (benchmarks/delay_study.py: 1.39 vs 1.40 um, 31.4 vs 32.3 um)
        (1, 1e-7, 5e-3, 100.0),
    ],
)
def test_prediction_follows_the_control_model_over_a_tick(
    substeps: int, dy: float, dv_rel: float, dp: float
) -> None:
    plant = make_plant("control", seed=0)
    plant.reset(0.0)
    for _ in range(20):
        plant.step(2.0, DT)
    tr = plant.truth()
    pred = StatePredictor(CylinderModel(), DT, substeps)
    params = plant.params
    x, p = pred.predict((tr.y, tr.v, tr.a), (tr.p1, tr.p2, tr.ps, tr.pt), [2.0],
                        params.eta, params.beta, params.b)
    plant.step(2.0, DT)
    after = plant.truth()
    # the same model: only the integration differs (RK4, 1 or 2 steps here, 4 in the plant)
    assert abs(x[0] - after.y) <= dy
    assert abs(x[1] - after.v) <= dv_rel * abs(after.v)
    assert abs(p[0] - after.p1) <= dp and abs(p[1] - after.p2) <= dp
    assert math.isfinite(x[2])


def test_the_default_is_one_substep() -> None:
    assert StatePredictor(CylinderModel(), DT).substeps == 1
