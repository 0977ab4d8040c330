"""ControlStep: the estimator and the law step over the time that really passed."""

from __future__ import annotations

import pytest

from bench.config import load_config
from bench.control_step import MAX_STEP_TICKS, ControlStep

CFG = load_config()
DT = CFG.loop.dt
P = (36e5, 34e5, 70e5, 1e5)
V = 0.02  # a steady 20 mm/s ramp [m/s]


def _ramp_velocity(ticks: list[int]) -> float:
    """The estimator's velocity after following y = V*t sampled at ``ticks``."""
    step = ControlStep(CFG, "pid", "control", 0.0)
    for k in ticks:
        step(k * DT, V * k * DT, P)
    return step.row[4]  # v_hat at the last sample


def test_skipped_ticks_are_one_longer_step_for_the_estimator() -> None:
    every = list(range(300))
    with_gaps = [k for k in every if k < 200 or k % 5 == 0]  # 4 of 5 ticks skipped at the end
    assert _ramp_velocity(every) == pytest.approx(V, rel=0.05)
    # stepped by one tick per call, the estimator saw this ramp five times faster (0.1 m/s)
    assert _ramp_velocity(with_gaps) == pytest.approx(V, rel=0.05)


def test_the_step_is_capped_at_the_stale_bound() -> None:
    step = ControlStep(CFG, "pid", "control", 0.0)
    seen = []
    for k in (0, 1, 4, 104):
        step(k * DT, 0.0, P)
        seen.append(step.estimator._dt)  # the step its last update was made with
    assert seen == pytest.approx([DT, DT, 3 * DT, MAX_STEP_TICKS * DT])
