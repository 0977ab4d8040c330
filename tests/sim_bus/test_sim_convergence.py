"""RK4 sub-step convergence (docs/plant.md): error falls with N; default N within tolerance."""

from __future__ import annotations

import pytest

from sim_bus.plant import convergence_study, make_plant

SINE_TOL = 0.01e-6  # m: max position error on the 3 V sine part
STEPS_TOL = 0.05e-6  # m: on the step part (friction reversals), 1/20 of the 1 um sensor LSB


@pytest.mark.parametrize("kind", ["full", "control"])
def test_error_falls_with_substeps_and_default_is_within_tolerance(kind: str) -> None:
    n_default = make_plant(kind).substeps
    ns = sorted({1, 2, n_default})
    rows = convergence_study(kind, ns, reference=100, duration=1.0)
    sine = [r[1] for r in rows]
    steps = [r[2] for r in rows]
    assert sine == sorted(sine, reverse=True) and steps == sorted(steps, reverse=True)
    assert sine[0] > 30 * sine[-1]  # 4th order on the smooth part: (4/1)^4 = 256
    _, e_sine, e_steps, _, dp1 = rows[ns.index(n_default)]
    assert e_sine < SINE_TOL
    assert e_steps < STEPS_TOL
    assert dp1 < 0.01e5  # Pa: 1/5 of the pressure noise
