"""psi, Psi (eqs. 4, 9) and the theta mapping."""

import math

from hypothesis import given
from hypothesis import strategies as st

from rac_core.model import (
    CylinderModel,
    big_psi,
    physical_from_theta,
    psi1,
    psi2,
    theta_from_physical,
)

M = CylinderModel()
PP, PT = 70e5, 1e5


def test_derived_geometry_matches_notes() -> None:
    assert math.isclose(M.v0, 2.0e-4, rel_tol=1e-12)
    assert math.isclose(M.c, 0.20, rel_tol=1e-12)
    assert math.isclose(M.omega_h(1.7e9), 1000.0, rel_tol=1e-3)


def test_true_thetas_match_notes() -> None:
    th = theta_from_physical(2.545e-7, 1.7e9, 400.0, M)
    assert math.isclose(th[0], 25.45, rel_tol=1e-3)
    assert math.isclose(th[1], 2.0e4, rel_tol=1e-12)
    assert math.isclose(th[2], 23.529, rel_tol=1e-3)


@given(
    eta=st.floats(1e-9, 1e-5),
    beta=st.floats(1e7, 3e9),
    b=st.floats(1.0, 1e5),
)
def test_theta_round_trip(eta: float, beta: float, b: float) -> None:
    back = physical_from_theta(*theta_from_physical(eta, beta, b, M), M)
    for got, want in zip(back, (eta, beta, b), strict=True):
        assert math.isclose(got, want, rel_tol=1e-12)


@given(
    y=st.floats(-M.stroke / 2, M.stroke / 2),
    p1=st.floats(PT * 1.0001, PP * 0.9999),
    p2=st.floats(PT * 1.0001, PP * 0.9999),
    u=st.floats(-10.0, 10.0),
)
def test_big_psi_positive_inside_pressure_band(y: float, p1: float, p2: float, u: float) -> None:
    assert big_psi(y, p1, p2, PP, PT, u, M) > 0.0


def test_psi_picks_the_active_orifice() -> None:
    p1, p2 = 40e5, 30e5
    assert psi1(p1, PP, PT, 1.0, M.alpha) == M.alpha * math.sqrt(PP - p1)
    assert psi1(p1, PP, PT, -1.0, M.alpha) == M.alpha * math.sqrt(p1 - PT)
    assert psi2(p2, PP, PT, 1.0, M.alpha) == M.alpha * math.sqrt(p2 - PT)
    assert psi2(p2, PP, PT, -1.0, M.alpha) == M.alpha * math.sqrt(PP - p2)
    # sign(0) = +1 (paper's definition below eq. 4)
    assert psi1(p1, PP, PT, 0.0, M.alpha) == psi1(p1, PP, PT, 1.0, M.alpha)
