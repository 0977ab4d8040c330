"""The timing model of [timing] (bench.timing) and the latency an offline run applies."""

from __future__ import annotations

import dataclasses

import pytest

from bench.config import TimingConfig, config_from_table, load_config
from bench.errors import ConfigError
from bench.offline import RunSpec, run_offline
from bench.timing import loop_latency, run_latency


def with_timing(**kw) -> object:
    cfg = load_config()
    return dataclasses.replace(cfg, timing=dataclasses.replace(cfg.timing, **kw))


def test_the_default_model_adds_up_the_bench_loop() -> None:
    lat = loop_latency(load_config())
    # PRES_FB 135 + POS_FB 135 bits (8 bytes with its tag), compute 100 us, VALVE_CMD 135 bits
    # at 1 Mbit/s
    assert lat.feedback_s == pytest.approx(270e-6) and lat.command_s == pytest.approx(135e-6)
    assert lat.arrival_s == pytest.approx(505e-6)
    assert lat.valve_policy == "next-cycle" and lat.applied_s == pytest.approx(1e-3)
    assert "505 us" in lat.describe()
    arrival = loop_latency(with_timing(valve_policy="on-arrival"))
    assert arrival.applied_s == arrival.arrival_s


def test_next_cycle_waits_for_the_next_sample_and_bitrate_scales_the_bus() -> None:
    cfg = with_timing(valve_policy="next-cycle")
    assert loop_latency(cfg).applied_s == pytest.approx(1e-3)
    assert loop_latency(with_timing(compute_s=700e-6)).applied_s == pytest.approx(2e-3)
    slow = dataclasses.replace(cfg, bus=dataclasses.replace(cfg.bus, bitrate=500_000))
    assert loop_latency(slow).arrival_s == pytest.approx(2 * 405e-6 + 100e-6)
    nominal = with_timing(stuffing="nominal", compute_s=50e-6)
    assert loop_latency(nominal).arrival_s == pytest.approx((222 + 50 + 111) * 1e-6)


def test_run_latency_names_and_seconds() -> None:
    cfg = load_config()
    assert run_latency(cfg) == 0.0  # the paper's loop by default
    assert run_latency(cfg, "tick") == 1e-3
    assert run_latency(cfg, "model") == pytest.approx(505e-6)
    assert run_latency(cfg, 0.3e-3) == 0.3e-3
    assert run_latency(with_timing(latency="model")) == pytest.approx(505e-6)
    with pytest.raises(ConfigError, match="latency"):
        run_latency(cfg, 0.5)


def test_timing_section_is_validated() -> None:
    assert load_config().timing == TimingConfig()
    cfg = config_from_table({"timing": {"latency": "model", "valve_policy": "next-cycle"}})
    assert cfg.timing.latency == "model" and cfg.timing.valve_policy == "next-cycle"
    assert config_from_table({"timing": {"latency": 3e-4}}).timing.latency == 3e-4
    for bad in ({"valve_policy": "whenever"}, {"stuffing": "typical"}, {"latency": "soon"},
                {"latency": -1e-3}, {"compute_s": 1.0}, {"bitrate": 1}):
        with pytest.raises(ConfigError, match="timing"):
            config_from_table({"timing": bad})


def test_offline_latency_acts_inside_the_tick_and_is_recorded() -> None:
    cfg = load_config()
    base = run_offline(cfg, RunSpec(plant="control", controller="pid", duration=0.3))
    late = run_offline(cfg, RunSpec(plant="control", controller="pid", duration=0.3,
                                    latency=0.4e-3))
    assert base.extra["latency_s"] == 0.0 and late.extra["latency_s"] == 0.4e-3
    a, b = base.log.to_log(), late.log.to_log()
    assert (a["y"][:2] == b["y"][:2]).all()  # the first command acts from 0.4 ms: tick 1 on
    assert (a["y_true"][50:] != b["y_true"][50:]).any()
    with pytest.raises(ConfigError, match="latency"):
        run_offline(cfg, RunSpec(plant="control", duration=0.1, latency=0.02))


def test_rac_check_times_the_compute_and_states_the_model() -> None:
    from bench.preflight import FAIL, PASS, WARN, loop_timing

    compute, model = loop_timing(with_timing(compute_s=1e-9), ticks=200)
    assert compute.name == "compute time" and compute.result == WARN  # nothing takes 1 ns
    assert "median" in compute.detail and "p99" in compute.detail
    assert model.result == PASS and "acts" in model.detail
    compute, _ = loop_timing(with_timing(compute_s=0.005), ticks=200)
    assert compute.result == PASS
    _, model = loop_timing(with_timing(compute_s=0.01), ticks=20)  # beyond 10 ticks in all
    assert model.result == FAIL and "latency" in model.detail
