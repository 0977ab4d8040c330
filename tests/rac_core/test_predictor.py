"""Delay compensation: which commands act when, and the prediction through the design model."""

import math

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


def test_prediction_follows_the_control_model_over_a_tick() -> None:
    plant = make_plant("control", seed=0)
    plant.reset(0.0)
    for _ in range(20):
        plant.step(2.0, DT)
    tr = plant.truth()
    pred = StatePredictor(CylinderModel(), DT)
    pp = plant.params
    x, p = pred.predict((tr.y, tr.v, tr.a), (tr.p1, tr.p2, tr.ps, tr.pt), [2.0],
                        pp.eta, pp.beta, pp.b)
    plant.step(2.0, DT)
    after = plant.truth()
    # the same model: only the integration differs (RK4, 2 steps here, 4 in the plant)
    assert abs(x[0] - after.y) <= 1e-8
    assert abs(x[1] - after.v) <= 1e-3 * abs(after.v)
    assert abs(p[0] - after.p1) <= 100.0 and abs(p[1] - after.p2) <= 100.0
    assert math.isfinite(x[2])
