"""The closed loop offline, in virtual time: the paper's experiment and the law's own dynamics.

Reference 0.01*sin(10 t) for 10 s, estimates starting 40% off (eta high, beta and b low, as in
the default config). Deterministic: fixed seeds, no clocks.
"""

import dataclasses
import math

import numpy as np
import pytest

from bench.config import Estimates, LoopConfig, ReferenceConfig, load_config
from bench.offline import RunSpec, run_offline
from bench.report import summary


@pytest.fixture(scope="module")
def cfg():
    return load_config()


def _run(cfg, **spec):
    result = run_offline(cfg, RunSpec(**spec))
    return result, summary(result.log.to_log(), result.truth, result.extra)


def test_rac_control_model_full_state_tracks_and_identifies_eta(cfg) -> None:
    _, s = _run(cfg, plant="control", controller="rac", state="full", duration=10.0)
    assert s["rms_error_second_half_um"] <= 2.0
    assert abs(s["eta_ratio"] - 1.0) <= 0.02


def test_rac_control_model_estimated_state(cfg) -> None:
    _, s = _run(cfg, plant="control", controller="rac", state="estimated", duration=10.0)
    assert s["rms_error_second_half_um"] <= 15.0


def test_rac_full_model_estimated_state_is_stable_and_bounded(cfg) -> None:
    """The paper's RAC on the full model (valve lag, block, friction) with estimated v, a.

    Stable only with the delay predictor ([predictor.full]); rac-notes' 'order 100 um' with full
    state. Bounded: the error stays small, the valve never saturates, the second half is no
    worse than the first.
    """
    result, s = _run(cfg, plant="full", controller="rac", state="estimated", duration=10.0)
    log = result.log.to_log()
    assert s["nonfinite_rows"] == 0
    assert s["rms_error_second_half_um"] <= 60.0
    assert s["max_error_second_half_um"] <= 200.0
    assert s["max_abs_u"] < 0.9 * cfg.rac_gains("full").u_max
    half = len(log) // 2
    e = log["y_true"] - log["y_d"]
    assert np.sqrt(np.mean(e[half:] ** 2)) <= np.sqrt(np.mean(e[:half] ** 2))


def test_pid_baseline_on_the_full_model(cfg) -> None:
    _, s = _run(cfg, plant="full", controller="pid", state="estimated", duration=10.0)
    assert s["rms_error_second_half_um"] <= 5.0


def test_estimates_stay_in_their_bounds_along_a_run(cfg) -> None:
    result, _ = _run(cfg, plant="control", controller="rac", state="estimated", duration=3.0)
    log = result.log.to_log()
    from bench.control_step import build_controller

    bounds = build_controller(cfg, "rac", "control").bounds()
    for key, name in (("th1", "theta1_hat"), ("th2", "theta2_hat"), ("th3", "theta3_hat")):
        lower, upper = bounds[key]
        assert np.all(log[name] >= lower) and np.all(log[name] <= upper)


def _exact_run(cfg, rate_hz: float):
    """Exact thetas, no dry friction (d = 0), full state, the nominal law, on the control model."""
    exact = Estimates(eta=cfg.plant.eta, beta=cfg.plant.beta, b=cfg.plant.b)
    plant = dataclasses.replace(
        cfg.plant, friction=dataclasses.replace(cfg.plant.friction, coulomb=0.0, static=0.0)
    )
    c = dataclasses.replace(
        cfg, plant=plant, initial=exact, nominal=exact,
        loop=LoopConfig(rate_hz=rate_hz), reference=ReferenceConfig(trajectory="paper-sine"),
    )
    result, _ = _run(c, plant="control", controller="nominal", state="full", duration=0.3)
    g = c.rac_gains("control")
    return result.log.to_log(), g.k1 + g.h / g.eps


def test_sigma_decays_at_the_designed_rate_with_exact_parameters(cfg) -> None:
    """With exact thetas and d = 0, eq. (15) gives sigma_dot = -(k1 + H/eps)*sigma.

    Checked at 10 kHz, where sampling barely matters. What is left after the decay is the
    zero-order hold: u is held while v changes, and the stiffness term 2*theta2*v/(c^2 - y^2)
    (~1e6 * v) turns that into a residual proportional to dt, so halving dt halves it.
    """
    log, rate = _exact_run(cfg, 10000.0)
    t, sigma = log["t"], log["sigma"]
    assert abs(sigma[0]) > 50.0  # the bare sine starts with e_v = -0.1 m/s: sigma(0) = -3k*0.1
    early = t <= 0.03
    predicted = sigma[0] * np.exp(-rate * t[early])
    assert np.max(np.abs(sigma[early] - predicted)) <= 0.03 * abs(sigma[0])
    residual_10k = np.max(np.abs(sigma[t > 0.05]))
    assert residual_10k <= 0.005 * abs(sigma[0])
    log5, _ = _exact_run(cfg, 5000.0)
    residual_5k = np.max(np.abs(log5["sigma"][log5["t"] > 0.05]))
    assert 1.6 <= residual_5k / residual_10k <= 2.4


def test_runs_are_deterministic(cfg) -> None:
    a, _ = _run(cfg, plant="full", controller="rac", state="estimated", duration=0.5, seed=3)
    b, _ = _run(cfg, plant="full", controller="rac", state="estimated", duration=0.5, seed=3)
    assert np.array_equal(a.log.array(), b.log.array(), equal_nan=True)  # nan: no such estimate


def test_seed_changes_the_sensor_noise_only(cfg) -> None:
    a, _ = _run(cfg, plant="control", controller="pid", state="estimated", duration=0.2, seed=1)
    b, _ = _run(cfg, plant="control", controller="pid", state="estimated", duration=0.2, seed=2)
    assert not np.array_equal(a.log["p1"], b.log["p1"])
    assert math.isclose(a.log["y_d"][-1], b.log["y_d"][-1])


def test_a_parameter_change_during_a_run_reaches_the_plant(cfg) -> None:
    """Robustness studies: air in the oil at t = 1 s (beta halved) changes the run from then on."""
    base, _ = _run(cfg, plant="control", controller="rac", state="full", duration=2.0)
    hit, _ = _run(cfg, plant="control", controller="rac", state="full", duration=2.0,
                  changes=((1.0, "beta", 0.85e9),))
    a, b = base.log.to_log(), hit.log.to_log()
    before = a["t"] < 1.0
    assert np.array_equal(a["p1"][before], b["p1"][before])
    assert not np.allclose(a["p1"][~before], b["p1"][~before])


def test_an_unknown_parameter_change_is_refused_before_the_run() -> None:
    from bench.errors import ConfigError

    with pytest.raises(ConfigError, match="betax"):
        RunSpec(changes=((1.0, "betax", 1.0),))
