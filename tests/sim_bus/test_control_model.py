"""sim_bus.control_model: the paper's eqs. (1)-(4) and (6), checked term by term."""

from __future__ import annotations

import math

import pytest

from rac_core.model import BAR
from sim_bus.control_model import make_derivative
from sim_bus.params import PlantParams
from sim_bus.plant import make_plant

P = PlantParams()
PP, PT = P.ps_nominal, P.pt_nominal


def sign(x: float) -> float:
    return 1.0 if x >= 0.0 else -1.0  # the paper's sign, sign(0) = 1


def gamma(u: float) -> float:
    return (1.0 + sign(u)) / 2.0


def psi_paper(p1: float, p2: float, u: float) -> tuple[float, float]:
    """Eq. (4) exactly as printed (with the sign factors)."""
    a = P.alpha
    psi1 = a * (gamma(u) * math.sqrt(abs(PP - p1)) * sign(PP - p1)
                + gamma(-u) * math.sqrt(abs(p1 - PT)) * sign(p1 - PT))
    psi2 = a * (gamma(u) * math.sqrt(abs(p2 - PT)) * sign(p2 - PT)
                + gamma(-u) * math.sqrt(abs(PP - p2)) * sign(PP - p2))
    return psi1, psi2


@pytest.mark.parametrize("u", [2.5, -1.5, 10.0])
def test_flow_is_eq3_and_rates_are_eq1_eq2(u: float) -> None:
    y, v, p1, p2 = 0.02, 0.05, 30 * BAR, 40 * BAR
    d = make_derivative(P)(y, v, p1, p2, PP, PT, u, 2)
    psi1, psi2 = psi_paper(p1, p2, u)
    q1, q2 = P.eta * psi1 * u, -P.eta * psi2 * u  # eq. (3)
    assert d[10] == pytest.approx(q1, rel=1e-14) and d[11] == pytest.approx(q2, rel=1e-14)
    v0 = P.dead_volume + P.area * P.stroke / 2
    v1, v2 = v0 + P.area * y, v0 - P.area * y
    assert d[1] == pytest.approx(P.beta / v1 * (q1 - P.area * v), rel=1e-12)  # eq. (2)
    assert d[2] == pytest.approx(P.beta / v2 * (q2 + P.area * v), rel=1e-12)
    h = P.friction.coulomb * math.tanh(v / P.friction.tanh_velocity)
    a = (P.area * (p1 - p2) - P.b * v - h) / P.mass  # eq. (1), horizontal
    assert d[0] == pytest.approx(a, rel=1e-12)
    assert d[3] == d[4] == 0.0  # ps, pt constant
    assert (d[8], d[9]) == (PP, PT)


def test_jerk_follows_eq6() -> None:
    """Along a run, da/dt (central difference) matches eq. (6)."""
    p = make_plant("control")
    dt = 1e-5
    for k in range(3000):
        p.step(3.0 * math.sin(10.0 * k * dt * 10), dt)
    before = p.truth()
    u = 2.0
    p.step(u, dt)
    mid = p.truth()
    p.step(u, dt)
    after = p.truth()
    jerk_fd = (after.a - before.a) / (2 * dt)
    # eq. (6), with h' = Fc/v_t * sech^2(v/v_t) for the tanh friction
    y, v, a, p1, p2 = mid.y, mid.v, mid.a, mid.p1, mid.p2
    psi1, psi2 = psi_paper(p1, p2, u)
    v0 = P.dead_volume + P.area * P.stroke / 2
    s, m, beta = P.area, P.mass, P.beta
    vt = P.friction.tanh_velocity
    hdot = P.friction.coulomb / vt / math.cosh(v / vt) ** 2 * a
    jerk = (beta * s / (m * (v0 + s * y)) * (P.eta * psi1 * u - s * v)
            - s * beta / (m * (v0 - s * y)) * (-P.eta * psi2 * u + s * v)
            - P.b / m * a - hdot / m)
    assert jerk_fd == pytest.approx(jerk, rel=2e-3, abs=1.0)


def test_initial_pressures_are_the_midpoint() -> None:
    tr = make_plant("control").truth()
    assert tr.p1 == tr.p2 == (PP + PT) / 2


def test_vertical_load_is_held_at_start() -> None:
    p = make_plant("control", PlantParams(gravity=9.81))
    tr = p.truth()
    assert tr.a == pytest.approx(0.0, abs=1e-9)
    assert tr.p1 - tr.p2 == pytest.approx(17.0 * 9.81 / 1e-3)
