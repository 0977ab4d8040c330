"""Reference trajectories: derivative consistency, C^3 joins, exact endpoints, limits."""

import math

import numpy as np
import pytest

from rac_core.trajectory import (
    SMOOTHSTEP7_PEAKS,
    TRAJECTORIES,
    MoveSequence,
    MultiSine,
    PaperSine,
    PointToPoint,
    StartupBlend,
    Waypoints,
    make_trajectory,
    smoothstep7,
)

SINE_T = np.linspace(0.0, 2.0 * math.pi / 10.0, 61)
SINE_Y = 0.01 * np.sin(10.0 * SINE_T)


def _cases():
    return {
        "paper-sine": (PaperSine(), (0.0, 2.0)),
        "point-to-point": (PointToPoint(0.01, -0.03, 0.4, t0=0.1), (0.0, 0.6)),
        "move-sequence": (MoveSequence(0.0, [(0.02, 0.3, 0.1), (-0.01, 0.5), (0.0, 0.2, 0.05)]),
                          (0.0, 1.3)),
        "multisine": (MultiSine(), (0.0, 2.0)),
        "waypoints-spline": (Waypoints(SINE_T, SINE_Y), (0.0, float(SINE_T[-1]))),
        "waypoints-stop": (Waypoints([0, 0.3, 0.5, 1.0], [0, 0.02, -0.01, 0.0], method="stop"),
                           (0.0, 1.0)),
        "blend": (StartupBlend(PaperSine(), 0.003, 0.25), (0.0, 0.5)),
    }


CASES = _cases()


def _scale(traj, t0, t1, n=4001):
    """Peak |y - y(t0)|, |v|, |a|, |j| over a dense grid, floored to avoid zero scales."""
    s = np.array([traj(float(t)) for t in np.linspace(t0, t1, n)])
    s[:, 0] -= s[0, 0]
    return np.maximum(np.abs(s).max(axis=0), 1e-12)


@pytest.mark.parametrize("name", list(CASES))
def test_derivatives_match_numerical_differentiation(name):
    traj, (t0, t1) = CASES[name]
    scale = _scale(traj, t0, t1)
    h = 1e-6
    rng = np.random.default_rng(0)
    for t in rng.uniform(t0, t1, 300):
        lo, hi = traj(t - h), traj(t + h)
        mid = traj(t)
        for k in range(3):  # d/dt of y, v, a vs v, a, j
            num = (hi[k] - lo[k]) / (2.0 * h)
            assert abs(num - mid[k + 1]) <= 1e-4 * scale[k + 1], (name, t, k)


@pytest.mark.parametrize("name", list(CASES))
def test_outputs_are_plain_floats(name):
    traj, (t0, t1) = CASES[name]
    for t in (t0 - 0.1, t0, 0.5 * (t0 + t1), t1, t1 + 0.1):
        out = traj(t)
        assert len(out) == 4
        assert all(type(x) is float for x in out), (name, t, out)


def _assert_c3_at(traj, t, scale, delta=1e-9):
    lo, hi = traj(t - delta), traj(t + delta)
    for k in range(4):
        assert abs(hi[k] - lo[k]) <= 1e-6 * scale[k] + 1e-12, (t, k, lo, hi)


def test_smoothstep7_ends_and_peaks():
    assert smoothstep7(0.0) == (0.0, 0.0, 0.0, 0.0)
    assert smoothstep7(1.0) == (1.0, 0.0, 0.0, 0.0)
    assert smoothstep7(-1.0) == (0.0, 0.0, 0.0, 0.0)
    assert smoothstep7(2.0) == (1.0, 0.0, 0.0, 0.0)
    for x in (1e-9, 1.0 - 1e-9):  # continuous into the clamped parts
        s = smoothstep7(x)
        assert abs(s[1]) < 1e-12 and abs(s[2]) < 1e-10 and abs(s[3]) < 1e-5
    s = np.array([smoothstep7(float(x)) for x in np.linspace(0, 1, 200001)])
    peaks = np.abs(s[:, 1:]).max(axis=0)
    np.testing.assert_allclose(peaks, SMOOTHSTEP7_PEAKS, rtol=1e-6)


def test_paper_sine_is_the_papers_reference():
    ref = PaperSine()
    assert ref(0.0) == (0.0, 0.1, -0.0, -10.0)
    y, _, a, _ = ref(0.3)
    assert y == 0.01 * math.sin(3.0)
    assert math.isclose(a, -math.sin(3.0), rel_tol=1e-12)


def test_point_to_point_endpoints_exact_and_peaks():
    mv = PointToPoint(0.01, -0.03, 0.4, t0=0.1)
    assert mv(0.1) == (0.01, 0.0, 0.0, 0.0)
    assert mv(0.0) == (0.01, 0.0, 0.0, 0.0)
    assert mv(0.5) == (-0.03, 0.0, 0.0, 0.0)
    assert mv(9.0) == (-0.03, 0.0, 0.0, 0.0)
    assert mv.t_end == 0.5
    scale = _scale(mv, 0.0, 0.6)
    _assert_c3_at(mv, 0.1, scale)
    _assert_c3_at(mv, 0.5, scale)
    d, T = 0.04, 0.4
    expected = (SMOOTHSTEP7_PEAKS[0] * d / T, SMOOTHSTEP7_PEAKS[1] * d / T**2,
                SMOOTHSTEP7_PEAKS[2] * d / T**3)
    np.testing.assert_allclose(_scale(mv, 0.1, 0.5, 40001)[1:], expected, rtol=1e-4)


def test_point_to_point_min_duration_respects_limits():
    d, vmax, amax, jmax = 0.05, 0.1, 1.0, 20.0
    T = PointToPoint.min_duration(d, vmax, amax, jmax)
    peaks = _scale(PointToPoint(0.0, d, T), 0.0, T, 40001)
    assert peaks[1] <= vmax * (1 + 1e-9) and peaks[2] <= amax * (1 + 1e-9)
    assert peaks[3] <= jmax * (1 + 1e-9)
    assert max(peaks[1] / vmax, peaks[2] / amax, peaks[3] / jmax) > 0.999  # one limit binds


def test_move_sequence_targets_dwells_and_c3_joins():
    seq = MoveSequence(0.0, [(0.02, 0.3, 0.1), (-0.01, 0.5), (0.0, 0.2, 0.05)])
    assert seq(-1.0) == (0.0, 0.0, 0.0, 0.0)
    assert seq(0.3) == (0.02, 0.0, 0.0, 0.0)
    assert seq(0.35) == (0.02, 0.0, 0.0, 0.0)  # dwell
    assert seq(0.9) == (-0.01, 0.0, 0.0, 0.0)
    assert seq(1.1) == (0.0, 0.0, 0.0, 0.0)
    assert seq(5.0) == (0.0, 0.0, 0.0, 0.0)
    assert math.isclose(seq.t_end, 1.15)
    scale = _scale(seq, 0.0, 1.2)
    for t in (0.0, 0.3, 0.4, 0.9, 1.1):
        _assert_c3_at(seq, t, scale)
    with pytest.raises(ValueError):
        MoveSequence(0.0, [])
    with pytest.raises(ValueError):
        MoveSequence(0.0, [(0.1, 0.0)])


def test_multisine_respects_limits_and_is_periodic():
    ms = MultiSine(base_hz=1.0, harmonics=(1, 3, 7, 15), amplitudes=0.01,
                   y_max=0.02, v_max=0.15, a_max=4.0, j_max=400.0)
    assert ms.scale < 1.0  # 10 mm at 15 Hz alone would need ~9 m/s^2
    s = np.array([ms(float(t)) for t in np.linspace(0.0, 1.0, 100001)])
    peaks = np.abs(s).max(axis=0)
    limits = (0.02, 0.15, 4.0, 400.0)
    assert all(p <= lim for p, lim in zip(peaks, limits, strict=True))
    assert all(p <= b * (1 + 1e-12) for p, b in zip(peaks, ms.peaks, strict=True))
    assert max(p / lim for p, lim in zip(peaks, limits, strict=True)) > 0.95  # not over-scaled
    for t in (0.123, 0.77):
        np.testing.assert_allclose(ms(t + 1.0), ms(t), rtol=1e-9, atol=1e-12)


def test_multisine_within_limits_is_unscaled_and_default_meets_binding_limit():
    small = MultiSine(base_hz=0.5, harmonics=(1, 2), amplitudes=(1e-3, 5e-4), phases=(0.0, 1.0))
    assert small.scale == 1.0
    assert small.amplitudes == (1e-3, 5e-4)
    assert small(0.0)[0] == 1e-3 * math.sin(0.0) + 5e-4 * math.sin(1.0)
    dflt = MultiSine()  # equal velocity amplitudes, normalised to the binding default limit
    s = np.array([dflt(float(t)) for t in np.linspace(0.0, 2.0, 200001)])
    ratio = np.abs(s).max(axis=0) / np.array([0.05, 0.1, 3.0, np.inf])
    assert ratio.max() <= 1.0 and ratio.max() > 0.97


def test_multisine_schroeder_phases_lower_the_crest_factor():
    harm = tuple(range(1, 11))
    schroeder = MultiSine(1.0, harm, 1e-3, y_max=1.0, v_max=10.0, a_max=1e3)
    aligned = MultiSine(1.0, harm, 1e-3, phases=[math.pi / 2] * 10, y_max=1.0, v_max=10.0,
                        a_max=1e3)
    assert schroeder.peaks[0] < 0.5 * aligned.peaks[0]


def test_waypoints_spline_exact_points_c3_and_accurate():
    t = np.linspace(0.0, 6 * 2 * math.pi / 10.0, 121)  # 20 points per period
    y = 0.01 * np.sin(10.0 * t)
    wp = Waypoints(t, y)
    for ti, yi in zip(t, y, strict=True):
        assert wp(float(ti))[0] == float(yi)
    assert wp(float(t[0])) == (float(y[0]), 0.0, 0.0, 0.0)  # at rest at the ends
    assert wp(float(t[-1])) == (float(y[-1]), 0.0, 0.0, 0.0)
    assert wp(-1.0) == (float(y[0]), 0.0, 0.0, 0.0)
    assert wp(99.0) == (float(y[-1]), 0.0, 0.0, 0.0)
    scale = _scale(wp, float(t[0]), float(t[-1]))
    for ti in t:
        _assert_c3_at(wp, float(ti), scale)
    ref = PaperSine()
    for tm in np.linspace(t[40], t[80], 997):  # away from the rest-clamped ends
        got, want = wp(float(tm)), ref(float(tm))
        for k, tol in enumerate((1e-9, 1e-8, 1e-7, 1e-6)):
            assert abs(got[k] - want[k]) <= tol * 10.0**k, (tm, k)


def test_waypoints_stop_rests_at_every_point_and_stays_in_range():
    t, y = [0.0, 0.3, 0.5, 1.0, 1.2], [0.0, 0.02, 0.02, -0.01, 0.0]
    wp = Waypoints(t, y, method="stop")
    for ti, yi in zip(t, y, strict=True):
        assert wp(ti) == (yi, 0.0, 0.0, 0.0)
    s = np.array([wp(float(x)) for x in np.linspace(0.0, 1.2, 12001)])
    assert s[:, 0].min() >= -0.01 and s[:, 0].max() <= 0.02
    flat = s[3000:5001]  # 0.3 .. 0.5 s: a flat stretch stays flat
    assert np.abs(flat[:, 0] - 0.02).max() < 1e-15 and np.abs(flat[:, 1:]).max() < 1e-12
    scale = _scale(wp, 0.0, 1.2)
    for ti in t:
        _assert_c3_at(wp, ti, scale)


def test_waypoints_many_points_and_validation():
    t = np.cumsum(np.random.default_rng(1).uniform(0.005, 0.015, 2000))
    wp = Waypoints(t, np.sin(t))
    for tm in np.linspace(t[200], t[-200], 50):
        _, v, _, j = wp(float(tm))
        assert abs(v - math.cos(tm)) < 1e-8 and abs(j + math.cos(tm)) < 1e-3
    with pytest.raises(ValueError):
        Waypoints([0.0, 1.0, 1.0], [0.0, 1.0, 2.0])
    with pytest.raises(ValueError):
        Waypoints([0.0, 1.0], [0.0])
    with pytest.raises(ValueError):
        Waypoints([0.0, 1.0], [0.0, 1.0], method="cubic")


def test_startup_blend_starts_at_rest_and_joins_exactly():
    sine = PaperSine()
    assert sine(0.0)[1] == pytest.approx(0.1)  # the bare sine demands 0.1 m/s at t = 0
    blend = StartupBlend(sine, 0.003, 0.25)
    assert blend(0.0) == (0.003, 0.0, 0.0, 0.0)
    assert blend(-0.5) == (0.003, 0.0, 0.0, 0.0)
    for t in (0.25, 0.2500001, 0.4, 3.0):
        assert blend(t) == sine(t)
    _assert_c3_at(blend, 0.25, _scale(blend, 0.0, 0.5))
    _assert_c3_at(blend, 0.0, _scale(blend, 0.0, 0.5))
    delayed = StartupBlend(sine, -0.002, 0.1, t0=1.0)
    assert delayed(1.0) == (-0.002, 0.0, 0.0, 0.0)
    assert delayed(1.1) == sine(1.1)


def test_make_trajectory_by_name_and_errors():
    assert set(TRAJECTORIES) == {"paper-sine", "point-to-point", "multisine", "waypoints"}
    assert make_trajectory("paper-sine")(0.0) == PaperSine()(0.0)
    p2p = make_trajectory("point-to-point", y0=0.0, y1=0.01, duration=0.5)
    assert isinstance(p2p, PointToPoint) and p2p(0.5)[0] == 0.01
    seq = make_trajectory("point-to-point", moves=[(0.01, 0.5, 0.2), (0.0, 0.5)])
    assert isinstance(seq, MoveSequence) and seq(0.6)[0] == 0.01
    assert isinstance(make_trajectory("multisine", base_hz=1.0, harmonics=[1, 2]), MultiSine)
    wp = make_trajectory("waypoints", times=[0, 1, 2], positions=[0, 0.01, 0], method="stop")
    assert wp(1.0)[0] == 0.01
    with pytest.raises(ValueError, match="multisine, paper-sine, point-to-point, waypoints"):
        make_trajectory("chirp")
    with pytest.raises(ValueError, match="amplitude"):
        make_trajectory("paper-sine", amplitud=0.01)
    with pytest.raises(ValueError):
        make_trajectory("point-to-point")
