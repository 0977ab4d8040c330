"""The ARC's structural claims, on the design model: exact flow inversion, a passive velocity
loop, estimates that never leave their boxes."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rac_core.arc import (
    ArcBounds,
    ArcController,
    ArcGains,
    ArcPrior,
    deviation_model,
    zoh_second_order,
)
from rac_core.model import BAR, CylinderModel, psi1, psi2
from sim_bus.plant import make_plant

MODEL = CylinderModel()
PRIOR = ArcPrior()
DT = 1.0e-3


def bare_gains(**kw: object) -> ArcGains:
    """The law alone: no lead, no block, no pre-compression, no adaptation, no rest band."""
    base = dict(valve_lead=False, block_inversion=False, precompression=False, adapt=False,
                lead_s=0.0, rest_band=0.0)
    base.update(kw)
    return ArcGains(**base)  # type: ignore[arg-type]


def load_flow(u: float, y: float, p: tuple[float, float, float, float]) -> float:
    """The load flow the control model delivers at command u (eqs. 3-4, weights of eq. 9)."""
    p1, p2, ps, pt = p
    ga = PRIOR.eta * u  # psi carries alpha
    q1 = ga * psi1(p1, ps, pt, u, MODEL.alpha)  # into chamber 1
    q2 = ga * psi2(p2, ps, pt, u, MODEL.alpha)  # out of chamber 2
    c = MODEL.c
    return ((c - y) * q1 + (c + y) * q2) / (2.0 * c)


@settings(max_examples=200, deadline=None)
@given(
    q=st.floats(-1.5e-4, 1.5e-4),
    y=st.floats(-0.16, 0.16),
    p1=st.floats(5 * BAR, 65 * BAR),
    p2=st.floats(5 * BAR, 65 * BAR),
)
def test_flow_inversion_is_exact_on_the_control_model(q: float, y: float, p1: float,
                                                      p2: float) -> None:
    ctrl = ArcController(MODEL, bare_gains(), PRIOR, ArcBounds(), DT)
    p = (p1, p2, 70 * BAR, 1 * BAR)
    u = ctrl._invert(q, y, *p)
    assert load_flow(u, y, p) == pytest.approx(q, rel=1e-9, abs=1e-15)


def test_velocity_loop_storage_decreases_with_exact_parameters() -> None:
    """An ideal flow source (v = Q/S, eq. 2 with C -> 0): e' = -k1*e - ki*int(e), so
    W = (ki*int(e)^2 + e^2)/2 has W' = -k1*e^2; sampled at 1 kHz it falls at every step."""
    g = bare_gains()
    ctrl = ArcController(MODEL, g, PRIOR, ArcBounds(disturbance=1.0), DT)
    ctrl.reset(0.0)
    p = (40 * BAR, 30 * BAR, 70 * BAR, 1 * BAR)
    y, yd = 2.0e-3, 0.0  # 2 mm off a fixed set point
    ws = []
    for _ in range(400):
        u = ctrl.update((yd, 0.0, 0.0, 0.0), (y, 0.0, 0.0), p, DT)
        e = y - yd
        ws.append(0.5 * (g.ki * ctrl.int_e**2 + e * e))
        y += load_flow(u, y, p) / MODEL.area * DT
    assert all(b < a for a, b in itertools.pairwise(ws))
    assert ws[-1] < 1e-6 * ws[0]


def test_zoh_second_order_matches_the_closed_form_step_response() -> None:
    wn, zeta = 2 * math.pi * 150.0, 0.7
    f11, f12, f21, f22, g1, g2 = zoh_second_order(wn, zeta, DT)
    x = xd = 0.0
    for _ in range(3):
        x, xd = f11 * x + f12 * xd + g1, f21 * x + f22 * xd + g2
    t = 3 * DT
    wd = wn * math.sqrt(1 - zeta * zeta)
    exact = 1 - math.exp(-zeta * wn * t) * (math.cos(wd * t) + zeta * wn / wd * math.sin(wd * t))
    assert x == pytest.approx(exact, abs=1e-12)


finite = st.floats(allow_nan=False, allow_infinity=False, width=64)


@settings(max_examples=300, deadline=None)
@given(
    steps=st.lists(
        st.tuples(
            st.floats(-0.2, 0.2), st.floats(-1.0, 1.0), st.floats(-50.0, 50.0),
            st.floats(-2000.0, 2000.0),  # y_d, v_d, a_d, j_d
            st.floats(-0.2, 0.2), st.floats(-1.0, 1.0), st.floats(-50.0, 50.0),  # y, v, a
            st.floats(-1 * BAR, 300 * BAR), st.floats(-1 * BAR, 300 * BAR),  # p1, p2
            st.floats(0.0, 300 * BAR), st.floats(-1 * BAR, 20 * BAR),  # ps, pt
            st.sampled_from([DT, DT, DT, 3 * DT, 12 * DT]), st.booleans(),
        ),
        min_size=1, max_size=60,
    )
)
def test_estimates_stay_in_their_boxes_whatever_the_inputs(steps: list[tuple]) -> None:
    box = ArcBounds()
    ctrl = ArcController(MODEL, ArcGains(rls_every=1, gamma_fc=1e14, gamma_lag=1e3), PRIOR,
                         box, DT)
    ctrl.reset(0.0)
    for yd, vd, ad, jd, y, v, a, p1, p2, ps, pt, dt, hold in steps:
        ctrl.hold_adaptation = hold
        u = ctrl.update((yd, vd, ad, jd), (y, v, a), (p1, p2, ps, pt), dt)
        assert math.isfinite(u) and abs(u) <= ctrl.gains.u_max
        b = ctrl.bounds()
        tel = dict(zip(("eta_h", "block_h", "fc_h", "d_h"),
                       (ctrl.eta_h, ctrl.block_h, ctrl.fc_h, ctrl.disturbance), strict=True))
        for name, value in tel.items():
            lo, hi = b[name]
            assert lo - 1e-12 * abs(lo) <= value <= hi + 1e-12 * abs(hi), name
        assert box.valve_lag[0] <= ctrl.lag_h <= box.valve_lag[1]


def test_reset_restores_the_prior() -> None:
    ctrl = ArcController(MODEL, ArcGains(), PRIOR, ArcBounds(), DT)
    for _ in range(50):
        ctrl.update((0.0, 0.1, 1.0, 0.0), (1e-4, 0.1, 1.0), (40 * BAR, 30 * BAR, 70 * BAR,
                                                               1 * BAR), DT)
    ctrl.reset(0.0)
    assert (ctrl.eta_h, ctrl.block_h, ctrl.fc_h, ctrl.int_e) == (PRIOR.eta, 1.0, PRIOR.coulomb,
                                                                  0.0)


@pytest.mark.parametrize("kw", [{"k1": 0.0}, {"ki": -1.0}, {"k3": -1.0}, {"rls_every": 0},
                                {"orifice_floor": 1.0}, {"gamma_fc": -1.0}])
def test_bad_gains_are_refused(kw: dict) -> None:
    with pytest.raises(ValueError):
        ArcGains(**kw)


@pytest.mark.parametrize("kw", [{"eta": (0.0, 2.0)}, {"block": (1.5, 2.0)},
                                {"coulomb": (10.0, 5.0)}, {"disturbance": 0.0},
                                {"valve_lag": (2e-3, 1e-3)}])
def test_bad_bounds_are_refused(kw: dict) -> None:
    with pytest.raises(ValueError):
        ArcBounds(**kw)


def _after_a_skip(accel: float, skipped: int, makeup: bool, error: float = 0.0,
                  scale: float = 1.0) -> float:
    """The command after ``skipped`` ticks without one, on y_d = accel*t^2/2 (v_d = 0.01 m/s
    at the start), the state ``error`` off the reference at that tick."""
    p = (40 * BAR, 30 * BAR, 70 * BAR, 1 * BAR)
    ctrl = ArcController(MODEL, bare_gains(skip_makeup=makeup, skip_makeup_scale=scale), PRIOR,
                         ArcBounds(), DT)
    ctrl.reset(0.0)

    def ref(t: float) -> tuple[float, float, float, float]:
        return (0.01 * t + 0.5 * accel * t * t, 0.01 + accel * t, accel, 0.0)

    for k in range(20):
        r = ref(k * DT)
        ctrl.update(r, r[:3], p, DT)
    n = skipped + 1
    r = ref((19 + n) * DT)
    return ctrl.update(r, (r[0] + error, r[1], r[2]), p, n * DT)


@pytest.mark.parametrize("skipped", [1, 2])
def test_after_skipped_ticks_the_command_makes_up_the_feed_forward_the_held_one_missed(
        skipped: int) -> None:
    """n - 1 skipped ticks held the last command where the feed-forward, on its trend
    r = (q_ff - q_ff_last)/n, wanted r, 2r ... more: the next command adds their sum,
    r*n*(n-1)/2, as flow. On a ramp the feed-forward does not move: nothing to make up,
    whatever error the skip left (the feedback answers that once, from the sample)."""
    for error in (0.0, 20e-6):
        plain = _after_a_skip(0.0, skipped, makeup=False, error=error)
        assert _after_a_skip(0.0, skipped, makeup=True, error=error) == plain
    extra = [_after_a_skip(2.0, k, makeup=True) - _after_a_skip(2.0, k, makeup=False)
             for k in (1, skipped)]
    assert extra[0] > 0.0  # accelerating: the held command was short of the feed-forward
    # r*n*(n-1)/2: r after one skipped tick, 3r after two (r the trend per tick)
    assert extra[1] / extra[0] == pytest.approx(skipped * (skipped + 1) / 2, rel=0.02)
    # skip_makeup_scale sends that share of it (the command is linear in the flow: no block)
    part = (_after_a_skip(2.0, skipped, makeup=True, scale=0.75)
            - _after_a_skip(2.0, skipped, makeup=False))
    assert part / extra[1] == pytest.approx(0.75, rel=1e-3)


def _commands(kd: float, skip_at: int | None, rate: float = 1.0e6, ticks: int = 30) -> list[float]:
    """The commands on a ramp with the load pressure rising at ``rate`` [Pa/s], no call at
    tick ``skip_at`` (a skipped tick); kd_skip = ``kd`` for 3 ticks."""
    ctrl = ArcController(MODEL, bare_gains(k3=120.0, kd_skip=kd, kd_skip_ticks=3), PRIOR,
                         ArcBounds(), DT)
    ctrl.reset(0.0)
    out, last = [], -1
    for k in range(ticks):
        if k == skip_at:
            continue
        t = k * DT
        r = (0.01 * t, 0.01, 0.0, 0.0)
        dp = 0.5 * rate * t
        p = (40 * BAR + dp, 30 * BAR - dp, 70 * BAR, 1 * BAR)
        out.append(ctrl.update(r, r[:3], p, (k - last) * DT))
        last = k
    return out


def test_the_pressure_rate_damps_only_for_kd_skip_ticks_after_a_skip() -> None:
    """Without skips kd_skip changes no command; from a skip it subtracts C*kd_skip*dPL/dt
    (as flow) for kd_skip_ticks ticks, then the law is the plain one again."""
    assert _commands(0.2, None) == _commands(0.0, None)
    plain, damped = _commands(0.0, 20), _commands(0.2, 20)
    diff = [b - a for a, b in zip(plain, damped, strict=True)]
    assert diff[:20] == [0.0] * 20 and diff[23:] == [0.0] * (len(diff) - 23)
    assert all(d < 0.0 for d in diff[20:23])  # PL rising: less flow into chamber 1
    # proportional to the rate (the command is linear in the flow here, no block; the
    # orifice drops differ a little on the steeper pressure ramp)
    fast = [b - a for a, b in zip(_commands(0.0, 20, 2.0e6), _commands(0.2, 20, 2.0e6),
                                  strict=True)]
    assert fast[21] / diff[21] == pytest.approx(2.0, rel=0.01)
    # and to kd_skip
    half = [b - a for a, b in zip(plain, _commands(0.1, 20), strict=True)]
    assert half[21] / diff[21] == pytest.approx(0.5, rel=1e-9)


def test_deviation_model_is_the_zoh_of_the_design_model_and_its_lq_regulator() -> None:
    """Phi = exp(A dt), Gamma = int exp(A s) ds B (against an eigen-decomposition); the row K
    is the LQ regulator of (dx, c) (against numpy's Riccati iteration, unscaled), and its loop
    settles: the deviation one held tick leaves is under 1 % within 20 ticks."""
    c_load = MODEL.v0 / (2.0 * PRIOR.beta)
    s, m, b = MODEL.area, MODEL.mass, PRIOR.b
    phi, gam, k = (np.array(x) for x in deviation_model(m, s, b, c_load, DT, 0.3))
    a = np.array([[0.0, 1.0, 0.0], [0.0, -b / m, s / m], [0.0, -s / c_load, 0.0]])
    w, v = np.linalg.eig(a)
    vi = np.linalg.inv(v)
    assert np.allclose(phi, (v @ np.diag(np.exp(w * DT)) @ vi).real, rtol=1e-9, atol=1e-12)
    iw = np.array([DT if abs(x) < 1e-9 else (np.exp(x * DT) - 1.0) / x for x in w])
    assert np.allclose(gam, (v @ np.diag(iw) @ vi @ np.array([0.0, 0.0, 1.0 / c_load])).real,
                       rtol=1e-9)
    az = np.block([[phi, gam[:, None]], [np.zeros((1, 3)), np.ones((1, 1))]])
    bz = np.r_[gam, 1.0][:, None]
    q = np.diag([1e12, 0.0, 0.0, 0.0])  # (dy / 1 um)^2
    r = np.array([[0.3 * (DT / s / 1e-6) ** 2]])  # 0.3 (dc*dt/S / 1 um)^2
    p = q.copy()
    for _ in range(3000):
        p = q + az.T @ p @ az - az.T @ p @ bz @ np.linalg.solve(r + bz.T @ p @ bz, bz.T @ p @ az)
    k_ref = -np.linalg.solve(r + bz.T @ p @ bz, bz.T @ p @ az)[0]
    assert np.allclose(k, k_ref, rtol=1e-6)
    loop = az + bz @ k[None, :]
    z = np.r_[gam, 0.0] * 1e-6  # one tick of 1 cm^3/s missed
    zn = np.linalg.matrix_power(loop, 20) @ z
    assert abs(zn[0]) < 0.01 * abs(z[0]) and abs(zn[2]) < 0.01 * abs(z[2])


def _skip_run(cancel: bool, skip_at: int | None, ticks: int
              ) -> tuple[list[tuple[float, float]], ArcController]:
    """The control model under the ARC from its true state, each command acting one tick after
    its sample (the bus's); no call at ``skip_at`` (the valve holds). (y, v) at each sample,
    the one after the last call's included."""
    plant = make_plant("control", seed=0)
    plant.reset(0.01)
    gains = bare_gains(k3=120.0, ki=3.5e4, latency_s=DT, skip_cancel=cancel)
    ctrl = ArcController(MODEL, gains, PRIOR, ArcBounds(), DT)
    ctrl.reset(0.01)
    u_next = u_now = 0.0
    last, ys = -1, []
    for k in range(ticks):
        t = k * DT
        tr = plant.truth()
        ys.append((tr.y, tr.v))
        if k != skip_at:
            r = (0.01 * math.cos(10.0 * t), -0.1 * math.sin(10.0 * t), -math.cos(10.0 * t),
                 10.0 * math.sin(10.0 * t))  # from rest at 10 mm
            u_next = ctrl.update(r, (tr.y, tr.v, tr.a), (tr.p1, tr.p2, tr.ps, tr.pt),
                                 (k - last) * DT)
            last = k
        plant.step(u_now, DT)
        u_now = u_next  # the command acts from the next sample on
    tr = plant.truth()
    ys.append((tr.y, tr.v))
    return ys, ctrl


@pytest.mark.parametrize(("skip_at", "share"), [(100, 0.4), (243, 0.35), (334, 0.25),
                                                (308, 0.8)])
def test_skip_cancel_models_the_held_tick_and_rings_the_mode_less_than_the_make_up(
        skip_at: int, share: float) -> None:
    """On the design model: without skips skip_cancel changes no command; after a skipped
    tick its model of the deviation is the plant's (to 15 %), and the skip's position error
    over the 40 ticks after is a fraction of what the one-tick make-up leaves (which rings the
    1000 rad/s mode: docs/tuning.md)."""
    ticks = skip_at + 42
    clean = _skip_run(True, None, ticks)[0]
    assert clean == _skip_run(False, None, ticks)[0]
    # the call after the skip predicts the deviation at the next sample (held tick included)
    ys, ctrl = _skip_run(True, skip_at, skip_at + 2)
    dy, dv = ys[-1][0] - clean[skip_at + 2][0], ys[-1][1] - clean[skip_at + 2][1]
    assert abs(dy) > 1e-8 and abs(dv) > 1e-5  # the held tick moved the plant: 0.01 um, 0.01 mm/s
    assert ctrl._dx[0] == pytest.approx(dy, rel=0.15)
    assert ctrl._dx[1] == pytest.approx(dv, rel=0.15)
    ys_c = _skip_run(True, skip_at, ticks)[0]
    ys_m = _skip_run(False, skip_at, ticks)[0]
    e_c = sum((a[0] - b[0]) ** 2 for a, b in zip(ys_c[skip_at:], clean[skip_at:], strict=True))
    e_m = sum((a[0] - b[0]) ** 2 for a, b in zip(ys_m[skip_at:], clean[skip_at:], strict=True))
    assert e_c < share * e_m  # measured 0.31, 0.25, 0.16; 0.61 at the reversal (friction)
