"""PID baseline: sign and size, saturation, anti-windup, feed-forward, reset."""

import math

import pytest

from rac_core.baselines import PidController, PidGains, nominal_velocity_gain
from rac_core.model import BAR, CylinderModel

M = CylinderModel()
P0 = (35.5e5, 35.5e5, 70e5, 1e5)  # p1, p2, ps, pt: centred, unloaded
DT = 1e-3


def _pid(**kw):
    return PidController(PidGains(**kw))


def test_nominal_velocity_gain_formula_and_value():
    eta = 2.545e-7
    k = nominal_velocity_gain(M, eta, 70 * BAR, 1 * BAR)
    assert k == pytest.approx(M.area / (eta * M.alpha * math.sqrt(69e5 / 2)), rel=1e-12)
    assert k == pytest.approx(24.9, abs=0.05)  # rac-notes: about 25 V/(m/s)
    assert PidGains().kff_v == pytest.approx(k, abs=0.05)


def test_proportional_and_derivative_sign_and_size():
    c = _pid(kp=2000.0, ki=0.0, kd=30.0, kff_v=0.0)
    u = c.update((0.001, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), P0, DT)  # behind the reference
    assert u == pytest.approx(2.0)
    u = c.update((0.0, 0.0, 0.0, 0.0), (0.001, 0.0, 0.0), P0, DT)  # ahead of it
    assert u == pytest.approx(-2.0)
    u = c.update((0.0, 0.01, 0.0, 0.0), (0.0, 0.0, 0.0), P0, DT)
    assert u == pytest.approx(0.3)
    assert c.telemetry()[0] == 0.0
    c.update((0.0, 0.0, 0.0, 0.0), (0.002, 0.0, 0.0), P0, DT)
    sigma, *thetas = c.telemetry()
    assert sigma == pytest.approx(0.002)  # e_y = y - y_d, the paper's sign (eq. 11)
    assert all(math.isnan(t) for t in thetas)


def test_integral_accumulates_error():
    c = _pid(kp=0.0, ki=1000.0, kff_v=0.0)
    for _ in range(100):
        u = c.update((0.001, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), P0, DT)
    assert c.integral == pytest.approx(0.001 * 100 * DT)
    assert u == pytest.approx(1000.0 * 1e-4)


def test_feed_forward_terms_equal_the_formula():
    c = _pid(kp=0.0, ki=0.0, kd=0.0, kff_v=24.9, kff_a=0.3)
    u = c.update((0.0, 0.1, 2.0, 0.0), (0.0, 0.1, 0.0), P0, DT)
    assert u == pytest.approx(24.9 * 0.1 + 0.3 * 2.0, rel=1e-12)


def test_flow_linearised_feed_forward_scale():
    kw = dict(kp=0.0, ki=0.0, kff_v=25.0, flow_linearise=True, nominal_drop=34.5 * BAR)
    # unloaded centred: drop = (69 bar)/2 = nominal -> scale 1
    assert _pid(**kw).update((0.0, 0.1, 0.0, 0.0), (0.0, 0.1, 0.0), P0, DT) == pytest.approx(2.5)
    # load of +20 bar opposing positive motion: drop (69 - 20)/2 = 24.5 bar
    p = (45.5e5, 25.5e5, 70e5, 1e5)
    c = _pid(**kw)
    assert c.update((0.0, 0.1, 0.0, 0.0), (0.0, 0.1, 0.0), p, DT) == pytest.approx(
        2.5 * math.sqrt(34.5 / 24.5))
    # the same load helps negative motion: drop (69 + 20)/2
    c = _pid(**kw)
    assert c.update((0.0, -0.1, 0.0, 0.0), (0.0, -0.1, 0.0), p, DT) == pytest.approx(
        -2.5 * math.sqrt(34.5 / 44.5))
    # collapsing drop: scale capped
    c = _pid(**kw, max_ff_scale=3.0)
    assert c.update((0.0, 0.1, 0.0, 0.0), (0.0, 0.1, 0.0), (70e5, 1e5, 70e5, 1e5), DT) == (
        pytest.approx(7.5))
    # off by default
    assert _pid(kp=0.0, ki=0.0, kff_v=25.0).velocity_ff_scale(0.1, p) == 1.0


def test_flow_linearisation_low_passes_the_pressures():
    c = _pid(kp=0.0, ki=0.0, kff_v=25.0, flow_linearise=True, drop_filter_tau=0.02)
    ref, x = (0.0, 0.1, 0.0, 0.0), (0.0, 0.1, 0.0)
    c.update(ref, x, P0, DT)  # filter starts at the unloaded measurement
    u = c.update(ref, x, (45.5e5, 25.5e5, 70e5, 1e5), DT)  # sudden 20 bar load
    assert 2.5 < u < 2.5 * 1.01  # moved only dt/(tau + dt) of the way
    for _ in range(300):
        u = c.update(ref, x, (45.5e5, 25.5e5, 70e5, 1e5), DT)
    assert u == pytest.approx(2.5 * math.sqrt(34.5 / 24.5), rel=1e-4)


def test_block_drop_is_subtracted_from_the_orifice_drop():
    rl, rt = 1e9, 6e13  # the intermediate block of rac-notes
    q = M.area * 0.1  # demanded flow at v_d = 0.1 m/s
    dp_b = rl * q + rt * q * q  # 1 + 6 bar
    kw = dict(kp=0.0, ki=0.0, kff_v=25.0, block_laminar=rl, block_turbulent=rt)
    # without flow_linearise: from the nominal drop
    c = _pid(**kw)
    assert c.velocity_ff_scale(0.1, P0) == pytest.approx(math.sqrt(34.5e5 / (34.5e5 - dp_b)))
    assert c.velocity_ff_scale(-0.1, P0) == c.velocity_ff_scale(0.1, P0)  # |Q|: symmetric
    assert c.velocity_ff_scale(0.0, P0) == 1.0
    u = c.update((0.0, 0.1, 0.0, 0.0), (0.0, 0.1, 0.0), P0, DT)
    assert u == pytest.approx(2.5 * math.sqrt(34.5 / 27.5), rel=1e-12)
    # with flow_linearise: from the measured drop, (69 - 20)/2 bar under a 20 bar load
    c = _pid(**kw, flow_linearise=True)
    p = (45.5e5, 25.5e5, 70e5, 1e5)
    assert c.update((0.0, 0.1, 0.0, 0.0), (0.0, 0.1, 0.0), p, DT) == pytest.approx(
        2.5 * math.sqrt(34.5 / (24.5 - 7.0)), rel=1e-12)
    # a block that leaves no drop: capped
    c = _pid(**{**kw, "block_turbulent": 1e16}, max_ff_scale=3.0)
    assert c.velocity_ff_scale(0.1, P0) == 3.0


def test_acceleration_feedback_sign_and_size():
    c = _pid(kp=0.0, ki=0.0, kff_v=0.0, ka=0.01)
    # accelerating faster than the reference: less command (damps the hydraulic mode)
    assert c.update((0.0, 0.0, 1.0, 0.0), (0.0, 0.0, 3.0), P0, DT) == pytest.approx(-0.02)
    assert c.update((0.0, 0.0, 1.0, 0.0), (0.0, 0.0, 0.0), P0, DT) == pytest.approx(0.01)


def test_new_terms_are_off_by_default():
    g = PidGains()
    assert g.ka == 0.0 and g.block_laminar == 0.0 and g.block_turbulent == 0.0
    c = PidController()
    assert c.velocity_ff_scale(0.1, P0) == 1.0
    ref = (0.001, 0.05, 2.0, 0.0)
    u = c.update(ref, (0.0, 0.04, math.nan), P0, DT)  # a is not read without ka
    assert u == pytest.approx(g.kff_v * 0.05 + g.kp * 0.001 + g.ki * 0.001 * DT)


def test_output_is_saturated():
    c = _pid(kp=1e5, ki=0.0)
    assert c.update((0.01, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), P0, DT) == 10.0
    assert c.u_unsat == pytest.approx(1000.0)
    assert c.update((-0.01, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), P0, DT) == -10.0
    assert _pid(kp=1e5, u_max=5.0).update((0.01, 0, 0, 0), (0, 0, 0), P0, DT) == 5.0


def test_anti_windup_freezes_integral_while_saturated_and_recovers():
    c = _pid(kp=5000.0, ki=5e4, kff_v=0.0)
    ref, stuck = (0.01, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0)  # 10 mm error: kp*e = 50 V
    for _ in range(2000):  # 2 s against the limit
        assert c.update(ref, stuck, P0, DT) == 10.0
    assert c.integral == 0.0  # never grew
    # error reverses (overshoot): the output leaves the limit at once, integral follows e
    u = c.update(ref, (0.0105, 0.0, 0.0), P0, DT)
    assert u == pytest.approx(5000.0 * -0.0005 + 5e4 * -0.0005 * DT)
    assert c.integral == pytest.approx(-0.0005 * DT)
    # while saturated, integrating toward the limit is blocked but away from it is allowed
    c = _pid(kp=5000.0, ki=5e4, kff_v=0.0)
    c.update((0.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), P0, DT)
    for _ in range(10):
        c.update((0.0, 1.0, 0.0, 0.0), (0.0, 1.0, 0.0), P0, DT)  # FF alone saturates (25 V)
    c.update((0.0, 1.0, 0.0, 0.0), (0.001, 1.0, 0.0), P0, DT)  # e < 0 pulls back
    assert c.integral == pytest.approx(-0.001 * DT)


def test_integral_grows_normally_below_the_limit():
    """Below the limit the conditional integration does not interfere."""
    c = _pid(kp=100.0, ki=100.0, kff_v=0.0)
    for _ in range(1000):
        c.update((0.001, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), P0, DT)
    assert c.integral == pytest.approx(0.001 * 1.0)


def test_reset_clears_state():
    c = _pid(kp=1000.0, ki=1e4, flow_linearise=True)
    for _ in range(50):
        c.update((0.001, 0.05, 0.0, 0.0), (0.0, 0.0, 0.0), (45e5, 25e5, 70e5, 1e5), DT)
    c.reset(0.003)
    assert c.integral == 0.0 and c.u_unsat == 0.0 and c.telemetry()[0] == 0.0
    fresh = _pid(kp=1000.0, ki=1e4, flow_linearise=True)
    args = ((0.001, 0.05, 0.0, 0.0), (0.0, 0.0, 0.0), P0, DT)
    assert c.update(*args) == fresh.update(*args)


def test_gains_are_validated():
    with pytest.raises(ValueError):
        PidGains(u_max=0.0)
    with pytest.raises(ValueError):
        PidGains(max_ff_scale=0.5)
    with pytest.raises(ValueError):
        PidGains(block_laminar=-1.0)
    with pytest.raises(ValueError):
        PidGains(block_turbulent=-1.0)


def test_update_returns_plain_float():
    c = PidController()
    assert type(c.update((0.001, 0.01, 0.1, 1.0), (0.0, 0.0, 0.0), P0, DT)) is float
    assert all(type(x) is float for x in c.telemetry())
