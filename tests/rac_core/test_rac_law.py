"""The RAC law in isolation: projection (eq. 18), bounds, saturation, robust forms."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rac_core.model import CylinderModel, theta_from_physical
from rac_core.rac import RacController, RacGains, ThetaBounds, project

M = CylinderModel()
TRUE = theta_from_physical(2.545e-7, 1.7e9, 400.0, M)
BOUNDS = ThetaBounds.around(TRUE, 0.3, 3.0)

finite = st.floats(-1e6, 1e6, allow_nan=False)


def test_project_stops_outward_updates_only() -> None:
    assert project(1.0, 5.0, 0.5, 1.0) == 0.0
    assert project(1.0, -5.0, 0.5, 1.0) == -5.0
    assert project(0.5, -5.0, 0.5, 1.0) == 0.0
    assert project(0.5, 5.0, 0.5, 1.0) == 5.0
    assert project(0.7, 5.0, 0.5, 1.0) == 5.0


@settings(max_examples=200, deadline=None)
@given(
    steps=st.lists(
        st.tuples(finite, finite, finite, finite, finite, finite, finite, finite),
        min_size=1,
        max_size=40,
    ),
    gain_scale=st.floats(1e-3, 1e6),
)
def test_estimates_stay_in_bounds_whatever_the_inputs(steps, gain_scale: float) -> None:
    gains = RacGains(gamma1=1.9e-5 * gain_scale, gamma2=12 * gain_scale, gamma3=0.07 * gain_scale)
    rac = RacController(M, gains, BOUNDS, TRUE)
    for yd, vd, ad, jd, y, v, a, dp in steps:
        y = math.fmod(y, 0.165)
        p1 = 35e5 + math.fmod(dp, 30e5)
        p2 = 70e5 - p1
        u = rac.update((yd * 1e-6, vd, ad, jd), (y, v, a), (p1, p2, 70e5, 1e5), 1e-3)
        assert abs(u) <= gains.u_max
        assert BOUNDS.contains((rac.th1, rac.th2, rac.th3))


def test_command_saturates_and_integral_does_not_wind_up() -> None:
    rac = RacController(M, RacGains(), BOUNDS, TRUE)
    p = (35e5, 35e5, 70e5, 1e5)
    for _ in range(100):
        u = rac.update((0.05, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), p, 1e-3)
    assert u == pytest.approx(10.0)
    # e_y < 0 keeps pushing u up: the integral must not have accumulated beyond one tick
    assert rac.int_e == pytest.approx(-0.05 * 1e-3)


def test_nominal_law_keeps_its_parameters() -> None:
    rac = RacController(M, RacGains(adapt=False), BOUNDS, TRUE)
    for i in range(50):
        rac.update((0.001 * i, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (40e5, 30e5, 70e5, 1e5), 1e-3)
    assert (rac.th1, rac.th2, rac.th3) == TRUE


def test_linear_and_sat_forms_agree_inside_the_boundary_layer() -> None:
    # With the same total gain inside |sigma| < eps the two robust terms are identical.
    lin = RacController(M, RacGains(robust="linear", adapt=False), BOUNDS, TRUE)
    sat = RacController(M, RacGains(robust="sat", adapt=False), BOUNDS, TRUE)
    args = ((1e-6, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (35e5, 35e5, 70e5, 1e5), 1e-3)
    assert lin.update(*args) == pytest.approx(sat.update(*args), rel=1e-12)
    assert abs(lin.sigma) < lin.gains.eps
    # Far outside, the saturated form is gentler (compare before the valve limit).
    lin.reset()
    sat.reset()
    args = ((2e-4, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (35e5, 35e5, 70e5, 1e5), 1e-3)
    lin.update(*args)
    sat.update(*args)
    assert abs(sat.sigma) > sat.gains.eps
    assert abs(sat.u_unsat) < abs(lin.u_unsat)


def test_bad_gains_and_bounds_are_refused() -> None:
    with pytest.raises(ValueError, match="robust"):
        RacGains(robust="tanh")
    with pytest.raises(ValueError, match="k must"):
        RacGains(k=0.0)
    with pytest.raises(ValueError, match="theta2"):
        ThetaBounds((1.0, 2.0, 1.0), (2.0, 1.0, 2.0))
    with pytest.raises(ValueError, match="outside"):
        RacController(M, RacGains(), BOUNDS, (1000.0, 1.0, 1.0))
