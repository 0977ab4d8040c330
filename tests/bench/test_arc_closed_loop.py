"""The ARC in closed loop on the full plant: a handful of the robustness suite's cases, with
bounds about a third above what `rac robustness` measured (docs/controller.md)."""

from __future__ import annotations

import pytest

from bench.robustness import Case, case_by_name, run_one


def _rel(est: tuple[float, float]) -> float:
    hat, true = est
    return abs(hat / true - 1.0)


def test_nominal_tracks_to_sub_micrometre_and_identifies_eta_and_the_block() -> None:
    out = run_one(case_by_name("nominal"), "arc", 0.0)
    assert out["rms_um"] < 0.5  # measured 0.37
    assert _rel(out["estimates"]["eta"]) < 0.02  # the paper sine: eta within 2 %
    assert _rel(out["estimates"]["block"]) < 0.05
    assert out["report"]["identifiable_eta"] == 1.0
    assert out["report"]["identifiable_block"] == 1.0


@pytest.mark.parametrize(("name", "bound"), [("block 2x", 0.55), ("valve 100 Hz", 0.65),
                                             ("friction x2", 0.75), ("beta -30 %", 0.6),
                                             ("static +30 %", 0.8)])
def test_plant_cases_stay_within_their_measured_bounds(name: str, bound: float) -> None:
    # measured 0.40, 0.47, 0.55, 0.45, 0.61
    assert run_one(case_by_name(name), "arc", 0.0)["rms_um"] < bound


@pytest.mark.parametrize(("name", "bound"), [("friction x2", 0.85), ("air at 5 s", 1.0)])
def test_at_one_tick_of_latency_the_dry_friction_cases_stay_within_their_bounds(
        name: str, bound: float) -> None:
    # measured 0.62 and 0.75 (the fair PID: 1.95 and 2.12)
    assert run_one(case_by_name(name), "arc", 1e-3)["rms_um"] < bound


def test_the_block_is_adapted_to_the_plant_s() -> None:
    out = run_one(case_by_name("block 2x"), "arc", 0.0)
    assert _rel(out["estimates"]["block"]) < 0.05  # measured 2.0 of 2.0
    out = run_one(case_by_name("friction x2"), "arc", 0.0)
    assert _rel(out["estimates"]["fc"]) < 0.2  # measured 53 N of 60


def test_multisine_identifies_eta_and_the_block_within_10_percent() -> None:
    out = run_one(case_by_name("multisine"), "arc", 0.0)
    assert _rel(out["estimates"]["eta"]) < 0.10
    assert _rel(out["estimates"]["block"]) < 0.10
    assert out["rms_um"] < 1.4  # measured 1.02


def test_at_the_bench_latency_with_gains_tuned_for_it() -> None:
    assert run_one(case_by_name("nominal"), "arc", 0.475e-3)["rms_um"] < 0.6  # measured 0.46


def test_a_slow_small_sine_identifies_eta_but_not_the_block_and_says_so() -> None:
    slow = Case("slow", "4 mm at 6 rad/s: 24 mm/s, the block drops at most 0.6 bar",
                {"reference": {"params": {"paper-sine": {"amplitude": 0.004, "omega": 6.0}}}})
    rep = run_one(slow, "arc", 0.0)["report"]
    assert rep["identifiable_eta"] == 1.0  # measured relative standard error 0.1 %
    assert rep["identifiable_block"] == 0.0  # measured standard error 0.13 (of 1.0)
    assert rep["block_se"] > 5 * rep["eta_rel_se"]
