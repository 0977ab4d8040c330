"""State estimator on synthetic sine motion with quantised position and noisy pressures."""

import math

import numpy as np
import pytest

from rac_core.estimator import EstimatorParams, StateEstimator
from rac_core.model import BAR, CylinderModel

M = CylinderModel()
DT = 1e-3
B = 400.0


def _data(seed=1, T=4.0, force=0.0, p_std=0.05 * BAR, quantum=1e-6, times=None):
    """Sine motion, pressures that produce it (eq. 1) plus an unmodelled force, sensor noise."""
    rng = np.random.default_rng(seed)
    t = np.arange(round(T / DT) + 1) * DT if times is None else times
    y = 0.01 * np.sin(10 * t)
    v = 0.1 * np.cos(10 * t)
    a = -np.sin(10 * t)
    dp = (M.mass * a + B * v + force) / M.area
    p1 = 35e5 + dp / 2 + rng.normal(0.0, p_std, len(t))
    p2 = 35e5 - dp / 2 + rng.normal(0.0, p_std, len(t))
    yq = np.round(y / quantum) * quantum if quantum > 0 else y
    return t, y, v, a, yq, p1, p2


def _run(est, yq, p1, p2, dts):
    est.reset(float(yq[0]))
    return np.array([
        est.update(float(yq[k]), float(p1[k]), float(p2[k]), float(dts[k]))
        for k in range(len(yq))
    ])


def _rms(x):
    return float(np.sqrt(np.mean(np.square(x))))


def test_default_noise_model_follows_sensor_spec():
    p = EstimatorParams()
    assert p.measurement_variance == pytest.approx(1e-12 / 12)
    assert p.accel_noise_variance(M) == pytest.approx(2 * (1e-3 * 5e3 / 17) ** 2)
    with pytest.raises(ValueError):
        EstimatorParams(position_resolution=0.0)
    with pytest.raises(ValueError):
        EstimatorParams(disturbance_psd=-1.0)


@pytest.mark.parametrize("seed", [1, 2])
def test_sine_velocity_and_acceleration_errors(seed):
    t, y, v, a, yq, p1, p2 = _data(seed)
    out = _run(StateEstimator(model=M, b_hat=B), yq, p1, p2, np.full(len(t), DT))
    half = slice(len(t) // 2, None)
    ev = _rms(out[half, 1] - v[half])
    ea = _rms(out[half, 2] - a[half])
    fd_v = _rms((np.diff(yq) / DT)[len(t) // 2 - 1:] - v[half])
    fd_a = _rms((np.diff(yq, 2) / DT**2)[len(t) // 2 - 2:] - a[half])
    # Measured: ev ~0.42-0.43 mm/s vs 0.54 mm/s for the finite difference; ea ~0.48 m/s^2 vs
    # 0.69 m/s^2 for the second difference. The 0.05 bar pressure noise (0.42 m/s^2 on a_p)
    # is the floor, so the gain over differencing is modest at this sensor spec.
    assert ev < 0.5e-3 and ev < 0.85 * fd_v
    assert ea < 0.55 and ea < 0.8 * fd_a
    assert np.abs(out[half, 2] - a[half]).max() < 2.5  # ~6 sigma of the a_p noise
    assert abs(np.mean(out[half, 1] - v[half])) < 2e-5
    assert _rms(out[half, 0] - y[half]) < 0.5e-6


def test_exact_data_is_tracked_closely():
    """No noise, no quantisation: checks the discretisation and the input path."""
    t, y, v, a, yq, p1, p2 = _data(p_std=0.0, quantum=0.0)
    out = _run(StateEstimator(model=M, b_hat=B), yq, p1, p2, np.full(len(t), DT))
    half = slice(len(t) // 2, None)
    assert np.abs(out[half, 0] - y[half]).max() < 1e-8
    assert np.abs(out[half, 1] - v[half]).max() < 2e-5
    assert np.abs(out[half, 2] - a[half]).max() < 0.02


def test_constant_unmodelled_force_is_absorbed_by_the_disturbance_state():
    force = 30.0  # N, like the Coulomb friction level; a_p is then biased by F/M = 1.76 m/s^2
    t, _, v, a, yq, p1, p2 = _data(force=force)
    half = slice(len(t) // 2, None)
    dts = np.full(len(t), DT)
    with_d = StateEstimator(model=M, b_hat=B)
    out = _run(with_d, yq, p1, p2, dts)
    assert abs(np.mean(out[half, 2] - a[half])) < 0.02
    assert abs(np.mean(out[half, 1] - v[half])) < 2e-5
    no_d = StateEstimator(EstimatorParams(disturbance_psd=0.0, disturbance_std0=0.0), M, b_hat=B)
    biased = _run(no_d, yq, p1, p2, dts)
    assert np.mean(biased[half, 2] - a[half]) == pytest.approx(force / M.mass, rel=0.05)
    a_p = (M.area * (p1 - p2) - B * out[:, 1]) / M.mass  # a = a_p + d_hat
    assert np.mean(out[half, 2] - a_p[half]) == pytest.approx(-force / M.mass, rel=0.02)


def test_b_hat_setter_changes_the_input_and_d_compensates():
    t, _, _, a, yq, p1, p2 = _data()
    half = slice(len(t) // 2, None)
    est = StateEstimator(model=M, b_hat=B)
    est.set_damping(0.0)  # wrong damping: a_p biased by +b*v/M, a slow (10 rad/s) error
    assert est.b_hat == 0.0
    out = _run(est, yq, p1, p2, np.full(len(t), DT))
    assert _rms(out[half, 2] - a[half]) < 0.6
    est.set_damping(17.0 * 23.5)  # theta3_hat * M
    assert est.b_hat == pytest.approx(399.5)


def test_variable_dt_is_handled():
    rng = np.random.default_rng(5)
    dts = rng.uniform(0.9e-3, 1.1e-3, 4000)
    times = np.concatenate([[0.0], np.cumsum(dts[1:])])
    t, _, v, a, yq, p1, p2 = _data(times=times)
    out = _run(StateEstimator(model=M, b_hat=B), yq, p1, p2, dts)
    half = slice(len(t) // 2, None)
    assert _rms(out[half, 1] - v[half]) < 0.5e-3
    assert _rms(out[half, 2] - a[half]) < 0.6


def test_reset_restores_initial_state_and_is_deterministic():
    t, _, _, _, yq, p1, p2 = _data(T=0.5)
    dts = np.full(len(t), DT)
    est = StateEstimator(model=M, b_hat=B)
    first = _run(est, yq, p1, p2, dts)
    std0 = (EstimatorParams().position_std0, EstimatorParams().velocity_std0,
            EstimatorParams().disturbance_std0)
    assert est.std != pytest.approx(std0)
    est.reset(0.004, 0.01)
    assert est.disturbance == 0.0 and est.std == pytest.approx(std0)
    dp = B * 0.01 / M.area  # pressures that hold v0 against the damping: a_p = 0
    y1, v1, a1 = est.update(0.004 + 0.01 * DT, 35e5 + dp / 2, 35e5 - dp / 2, DT)
    assert y1 == pytest.approx(0.004 + 0.01 * DT, abs=1e-9)
    assert v1 == pytest.approx(0.01, rel=1e-6) and abs(a1) < 1e-6
    again = _run(est, yq, p1, p2, dts)
    np.testing.assert_array_equal(first, again)


def test_per_sample_update_uses_plain_floats():
    est = StateEstimator(EstimatorParams(), M, DT)  # positional order: params, model, dt
    est.reset(0.0)
    for k in range(5):
        out = est.update(1e-6 * k, 35.1e5, 34.9e5, 1e-3)
        assert all(type(x) is float for x in out)
    assert all(type(getattr(est, n)) is float for n in
               ("_y", "_v", "_d", "_ap", "_p00", "_p01", "_p11", "_p22", "_q00"))
    assert math.isfinite(sum(est.std))


def _ramp(est, ticks, v=0.02, dp=B * 0.02 / M.area):
    """Feed y = v*t at the given ticks (pressures holding v against the damping: a_p = 0),
    each update over the time since the previous sample; the last (y, v, a)."""
    est.reset(0.0)
    last = ticks[0]
    out = None
    for k in ticks:
        out = est.update(v * k * DT, 35e5 + dp / 2, 35e5 - dp / 2, max(1, k - last) * DT)
        last = k
    return out


def test_a_skipped_sample_is_one_longer_step_not_a_velocity_spike():
    every = list(range(300))
    gaps = [k for k in every if k < 200 or k % 5 == 0]  # 4 of 5 samples missing at the end
    assert _ramp(StateEstimator(model=M, b_hat=B), every)[1] == pytest.approx(0.02, rel=0.01)
    assert _ramp(StateEstimator(model=M, b_hat=B), gaps)[1] == pytest.approx(0.02, rel=0.01)
    # the finding this replaces: stepped 1 ms per sample, the gaps read as a 5x faster ramp
    one_ms = StateEstimator(model=M, b_hat=B)
    one_ms.reset(0.0)
    for k in gaps:
        v1 = one_ms.update(0.02 * k * DT, 35e5 + 4e3, 35e5 - 4e3, DT)[1]
    assert v1 == pytest.approx(0.1, rel=0.05)


def test_a_repeated_sample_is_predicted_over_not_measured_again():
    dp = B * 0.02 / M.area
    pa, pb = 35e5 + dp / 2, 35e5 - dp / 2
    est = StateEstimator(model=M, b_hat=B)
    _ramp(est, list(range(200)))
    std_before = est.std
    y, v, _ = est.predict(DT)  # tick 200: no new sample
    assert v == pytest.approx(0.02, rel=0.01) and y == pytest.approx(0.02 * 200 * DT, abs=2e-8)
    assert est.std[0] > std_before[0]  # no measurement: the position is less certain
    y, v, _ = est.update(0.02 * 201 * DT, pa, pb, DT)  # tick 201: the next sample, no jump
    assert v == pytest.approx(0.02, rel=0.01)
    # what it replaces: the old sample taken as a fresh one pulls the velocity toward zero
    # and the next sample then jumps it up
    old = StateEstimator(model=M, b_hat=B)
    _ramp(old, list(range(200)))
    assert old.update(0.02 * 199 * DT, pa, pb, DT)[1] < 0.6 * 0.02
    assert old.update(0.02 * 201 * DT, pa, pb, DT)[1] > 1.3 * 0.02


def test_predict_needs_a_first_sample():
    est = StateEstimator(model=M, b_hat=B)
    with pytest.raises(RuntimeError):
        est.predict(DT)


@pytest.mark.parametrize("h", [0.0, DT, 2 * DT, 5 * DT])
def test_misfit_is_in_sigmas_of_the_innovation_predicted_over_the_step(h):
    """misfit(y, h) = |y - y_pred(h)| / sqrt(P00(h) + R), P(h) the time update's covariance
    (what ``predict(h)`` then holds), not the posterior's; and it changes no state."""
    _, _, _, _, yq, p1, p2 = _data(T=0.3)
    a, b = StateEstimator(model=M, b_hat=B), StateEstimator(model=M, b_hat=B)
    for est in (a, b):
        _run(est, yq, p1, p2, [DT] * len(yq))
    y_meas = float(yq[-1]) + 3e-6
    before = a.std
    fit = a.misfit(y_meas, h)
    assert a.std == before and a.misfit(y_meas, h) == fit
    y_pred = b.predict(h)[0]
    sd = b.std[0]
    want = abs(y_meas - y_pred) / math.sqrt(sd * sd + b.params.measurement_variance)
    assert fit == pytest.approx(want, rel=1e-9)
    if h > 0.0:  # the velocity's uncertainty over the step widens it
        assert sd > before[0]
