"""A command acting a latency after its sample: the split step, and DelayedCommand."""

from __future__ import annotations

import math

import pytest

from sim_bus.latency import DelayedCommand, applied_latency, step_split
from sim_bus.plant import make_plant, study_command

DT = 1e-3


def commands(n: int) -> list[float]:
    return [study_command(k * DT) for k in range(n)]


def run_delayed(kind: str, latency: float, us: list[float], substeps: int | None = None):
    plant = make_plant(kind, substeps=substeps)
    delay = DelayedCommand(latency, DT)
    out = []
    for u in us:
        delay.step(plant, u)
        out.append(plant.truth())
    return out


def run_fine(kind: str, latency: float, us: list[float], fine: float, substeps: int):
    """The plant stepped at ``fine`` (a divisor of the latency's fraction of a tick), the
    command switched at the instant it acts: u_k from t_k + latency on."""
    plant = make_plant(kind, substeps=substeps)
    per_tick = round(DT / fine)
    out = []
    for k in range(len(us)):
        for j in range(per_tick):
            t = k * DT + j * fine
            i = math.floor((t - latency) / DT + 1e-9)  # the newest sample acting at t
            plant.step(us[i] if i >= 0 else 0.0, fine)
        out.append(plant.truth())
    return out


def test_latency_zero_is_the_plain_step_bit_for_bit() -> None:
    us = commands(300)
    plain = make_plant("full")
    for u in us:
        plain.step(u, DT)
    delayed = run_delayed("full", 0.0, us)[-1]
    assert delayed == plain.truth()


@pytest.mark.parametrize("kind", ["control", "full"])
def test_split_step_equals_a_finer_run_switched_at_that_instant(kind: str) -> None:
    # 0.25 ms at 4 sub-steps per ms: both runs take the same 0.25 ms RK4 sub-steps, so they
    # agree to rounding (bit for bit with the ideal valve, whose state carries no spool error)
    us = commands(800)
    split = run_delayed(kind, 0.25e-3, us)
    fine = run_fine(kind, 0.25e-3, us, 0.25e-3, substeps=4)
    for a, b in zip(split, fine, strict=True):
        if kind == "control":
            assert (a.y, a.v, a.p1, a.p2) == (b.y, b.v, b.p1, b.p2)
        else:
            assert a.y == pytest.approx(b.y, rel=1e-11, abs=1e-15)
            assert a.p1 == pytest.approx(b.p1, rel=1e-11)


@pytest.mark.parametrize("kind", ["control", pytest.param("full", marks=pytest.mark.slow)])
def test_split_step_converges_to_the_switch_instant(kind: str) -> None:
    # 0.3 ms is on no sub-step boundary of the default grid: against a run at 0.1 ms steps and
    # 200 sub-steps per ms, the split step is far closer than a switch at either tick boundary
    us = commands(1000)
    ref = run_fine(kind, 0.3e-3, us, 1e-4, substeps=200)
    split = run_delayed(kind, 0.3e-3, us)
    early = run_delayed(kind, 0.0, us)
    late = run_delayed(kind, DT, us)

    def err(run):
        return max(abs(a.y - b.y) for a, b in zip(run, ref, strict=True))

    assert err(split) < 1e-7  # 0.1 um: a tenth of the position sensor's resolution
    assert err(split) < 0.02 * min(err(early), err(late))


def test_whole_ticks_of_latency_shift_the_commands() -> None:
    us = commands(400)
    shifted = run_delayed("full", 2 * DT, us)
    plain = run_delayed("full", 0.0, [0.0, 0.0, *us[:-2]])
    assert shifted == plain


def test_step_split_keeps_the_plant_clock_on_the_tick() -> None:
    plant = make_plant("full")
    for _ in range(1000):
        step_split(plant, 1.0, 2.0, 0.3e-3, DT)
    assert plant.t == pytest.approx(1.0, abs=1e-12)


def test_applied_latency_by_valve_policy() -> None:
    assert applied_latency(0.43e-3, "on-arrival", DT) == 0.43e-3
    assert applied_latency(0.43e-3, "next-cycle", DT) == DT
    assert applied_latency(1.2e-3, "next-cycle", DT) == 2 * DT
    assert applied_latency(DT, "next-cycle", DT) == DT
    assert applied_latency(0.0, "next-cycle", DT) == 0.0
    with pytest.raises(ValueError, match="policy"):
        applied_latency(0.1e-3, "sometimes", DT)
    with pytest.raises(ValueError, match="latency"):
        DelayedCommand(-1e-6, DT)
