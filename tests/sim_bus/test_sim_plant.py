"""Behaviour both plants share (sim_bus.plant API): rest, symmetry, stops, floor, set_param."""

from __future__ import annotations

import math

import pytest

from rac_core.model import BAR
from sim_bus import plant as plant_mod
from sim_bus.control_model import ControlModelPlant
from sim_bus.full_model import FullModelPlant
from sim_bus.integrator import CountingDerivative
from sim_bus.params import ParamError, PlantParams
from sim_bus.plant import Plant, PlantTruth, end_stop_force, make_plant, spool_transition

KINDS = ("full", "control")
DT = 1e-3


def run(plant: Plant, command, seconds: float, dt: float = DT) -> list[PlantTruth]:
    out = []
    for k in range(round(seconds / dt)):
        plant.step(command(k * dt), dt)
        out.append(plant.truth())
    return out


def first_peak_time(kind: str, beta: float) -> float:
    """Time of the first velocity peak after a 1 V step: half a hydraulic period."""
    p = make_plant(kind)
    p.set_param("beta", beta)
    vs = [tr.v for tr in run(p, lambda t: 1.0, 0.02, dt=1e-4)]
    k = next(i for i in range(1, len(vs) - 1) if vs[i - 1] < vs[i] >= vs[i + 1])
    return k * 1e-4


def test_factory_and_protocol() -> None:
    assert isinstance(make_plant("full"), FullModelPlant)
    assert isinstance(make_plant("control"), ControlModelPlant)
    for kind in KINDS:
        p = make_plant(kind, PlantParams(), seed=3, substeps=2)
        assert isinstance(p, Plant) and p.substeps == 2 and p.t == 0.0
    with pytest.raises(ValueError, match="kind"):
        make_plant("hybrid")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="substeps"):
        make_plant("full", substeps=0)


@pytest.mark.parametrize("kind", KINDS)
def test_initial_equilibrium_and_nothing_moves_at_rest(kind: str) -> None:
    p = make_plant(kind)
    p.reset(0.01)
    tr0 = p.truth()
    assert tr0.p1 == tr0.p2 == pytest.approx(35.5 * BAR)
    assert (tr0.ps, tr0.pt) == (pytest.approx(70 * BAR), pytest.approx(1 * BAR))
    assert tr0.a == 0.0 and tr0.q1 == 0.0 and tr0.q2 == 0.0
    for _ in range(300):
        p.step(0.0, DT)
    tr = p.truth()
    assert p.t == pytest.approx(0.3)
    assert (tr.y, tr.v, tr.a) == (0.01, 0.0, 0.0)
    assert (tr.p1, tr.p2, tr.ps, tr.pt, tr.spool) == (tr0.p1, tr0.p2, tr0.ps, tr0.pt, 0.0)


@pytest.mark.parametrize("kind", KINDS)
def test_plus_and_minus_u_give_mirrored_responses(kind: str) -> None:
    def cmd(t: float) -> float:
        return 3.0 * math.sin(10.0 * t) + (2.0 if t > 0.2 else 0.0)

    up = run(make_plant(kind), cmd, 0.4)
    down = run(make_plant(kind), lambda t: -cmd(t), 0.4)
    for a, b in zip(up, down, strict=True):
        assert a.y == pytest.approx(-b.y, abs=1e-12)
        assert a.v == pytest.approx(-b.v, abs=1e-10)
        assert a.p1 == pytest.approx(b.p2, abs=1e-3)
        assert a.ps == pytest.approx(b.ps, abs=1e-3)
    assert max(abs(a.y) for a in up) > 5e-3  # it did move


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("u", [10.0, -10.0])
def test_end_stops_hold(kind: str, u: float) -> None:
    p = make_plant(kind)
    half = 0.5 * p.params.stroke
    trs = run(p, lambda t: u, 1.5)
    assert max(abs(tr.y) for tr in trs) <= half + 0.2e-3  # at most 0.2 mm into the stop
    assert abs(trs[-1].y) > half  # it is resting on the stop
    assert abs(trs[-1].v) < 1e-4
    assert trs[-1].f_stop * u < 0.0  # the stop pushes back


@pytest.mark.parametrize(
    ("kind", "params", "command"),
    [
        ("full", PlantParams(mass=100.0), lambda t: 10.0 if t < 0.3 else 0.0),
        ("control", PlantParams(), lambda t: 10.0 if (t // 0.025) % 2 == 0 else -10.0),
    ],
)
def test_pressures_never_below_zero_absolute(kind: str, params: PlantParams, command) -> None:
    """A heavy load stopped hard (full) or bang-bang (control) cavitates; p stays at the floor."""
    trs = run(make_plant(kind, params), command, 0.6)
    floor = params.cavitation_pressure
    assert min(min(tr.p1, tr.p2, tr.ps, tr.pt) for tr in trs) >= floor > 0.0
    assert max(tr.void_volume for tr in trs) > 0.0  # the floor was exercised
    assert min(min(tr.p1, tr.p2) for tr in trs) == floor


@pytest.mark.parametrize("kind", KINDS)
def test_lower_beta_lowers_natural_frequency(kind: str) -> None:
    t_nominal = first_peak_time(kind, 1.7e9)
    t_soft = first_peak_time(kind, 1.7e9 / 4.0)
    assert t_soft > 1.6 * t_nominal  # omega_h ~ sqrt(beta): ideally 2x
    assert 2.5e-3 < t_nominal < 5.5e-3  # half a period at ~1000 rad/s (valve lag on the full)


@pytest.mark.parametrize("kind", KINDS)
def test_set_param_changes_behaviour(kind: str) -> None:
    def speed(u: float = 3.0, **changes: float) -> float:
        p = make_plant(kind)
        for name, value in changes.items():
            p.set_param(name.replace("__", "."), value)
        return run(p, lambda t: u, 0.1)[-1].v

    v0 = speed()
    assert speed(eta=2.545e-7 / 2) < 0.7 * v0
    assert speed(friction__coulomb=300.0) < v0
    if kind == "full":  # the block dominates at full opening
        assert speed(10.0, block__scale=0.25) > 1.5 * speed(10.0)
    else:
        assert speed(ps_nominal=50 * BAR) < 0.9 * v0


def test_full_model_supply_setting_is_the_pump_setting() -> None:
    """Lowered, the pump stops until the accumulator drains to the new setting (seconds)."""
    p = make_plant("full")
    p.set_param("ps_nominal", 50 * BAR)
    trs = run(p, lambda t: 3.0 * math.sin(10.0 * t), 4.0)
    assert trs[100].ps > 65 * BAR  # the accumulator holds it at first
    assert 48 * BAR < trs[-1].ps < 50 * BAR  # then the droop line below the new setting
    p.set_param("ps_nominal", 70 * BAR)
    assert run(p, lambda t: 0.0, 1.0)[-1].ps == pytest.approx(70 * BAR, abs=0.05 * BAR)


@pytest.mark.parametrize("kind", KINDS)
def test_set_param_rejects_unknown_names(kind: str) -> None:
    p = make_plant(kind)
    with pytest.raises(ParamError, match="unknown parameter 'betta'"):
        p.set_param("betta", 1e9)
    with pytest.raises(ParamError, match="beta"):
        p.set_param("beta", -1.0)
    assert p.params.beta == 1.7e9  # a rejected change leaves the plant as it was


def test_control_model_refuses_parameters_it_does_not_use() -> None:
    p = make_plant("control")
    for name in ("block.scale", "supply_line.pump_flow_max", "valve.natural_frequency_hz"):
        with pytest.raises(ParamError, match="not used by the control model"):
            p.set_param(name, 1.0)
    p.set_param("ps_nominal", 60 * BAR)  # a constant of this model: applies at once
    assert p.truth().ps == 60 * BAR


def test_reset_replays_exactly() -> None:
    for kind in KINDS:
        p = make_plant(kind, seed=11)
        a = [(p.step(3.0 * math.sin(10 * k * DT), DT), p.measure())[1] for k in range(200)]
        p.reset()
        b = [(p.step(3.0 * math.sin(10 * k * DT), DT), p.measure())[1] for k in range(200)]
        assert a == b
        assert make_plant(kind, seed=12).measure() != make_plant(kind, seed=11).measure()


def test_measure_goes_through_the_sensor_model() -> None:
    p = make_plant("full", seed=5)
    run(p, lambda t: 2.0, 0.05)
    y, p1, p2, ps, pt = p.measure()
    tr = p.truth()
    assert abs(y - tr.y) <= 0.5e-6 and round(y / 1e-6) == pytest.approx(y / 1e-6)
    assert y != tr.y
    for meas, true in ((p1, tr.p1), (p2, tr.p2), (ps, tr.ps), (pt, tr.pt)):
        assert meas != true and abs(meas - true) < 0.3 * BAR


@pytest.mark.parametrize("kind", KINDS)
def test_step_length_is_free(kind: str) -> None:
    """Two 0.5 ms steps equal one 1 ms step (same sub-step length, exact spool)."""
    a, b = make_plant(kind), make_plant(kind)
    for k in range(100):
        u = 3.0 * math.sin(10 * k * DT)
        a.step(u, DT)
        b.step(u, DT / 2)
        b.step(u, DT / 2)
    assert a.truth().y == pytest.approx(b.truth().y, abs=1e-9)
    assert b.t == pytest.approx(a.t)


def test_bad_inputs() -> None:
    p = make_plant("full")
    with pytest.raises(ValueError, match="NaN"):
        p.step(float("nan"), DT)
    with pytest.raises(ValueError, match="dt"):
        p.step(1.0, 0.0)
    with pytest.raises(ValueError, match="stroke"):
        p.reset(0.2)
    p.step(1e6, DT)  # saturated, not an error
    assert 0.0 < p.spool() <= 10.0


def test_true_acceleration_is_the_derivative_of_velocity() -> None:
    for kind in KINDS:
        p = make_plant(kind)
        trs = run(p, lambda t: 3.0 * math.sin(10.0 * t), 0.3, dt=1e-4)
        for k in range(1000, 2990, 97):
            dv = (trs[k + 1].v - trs[k - 1].v) / 2e-4
            assert trs[k].a == pytest.approx(dv, abs=0.02 + 0.02 * abs(dv))


def test_spool_transition_is_the_exact_second_order_step_response() -> None:
    w, z = 2 * math.pi * 150.0, 0.7
    wd = w * math.sqrt(1 - z * z)
    for tau in (1e-4, 1e-3, 5e-3):
        f11, _, f21, _ = spool_transition(w, z, tau)
        # unit step from rest: x = 1 + e, e(0) = -1
        x = 1.0 - f11
        exact = 1.0 - math.exp(-z * w * tau) * (math.cos(wd * tau) + z / math.sqrt(1 - z * z)
                                                * math.sin(wd * tau))
        assert x == pytest.approx(exact, abs=1e-12)
        assert -f21 == pytest.approx(w * w * math.exp(-z * w * tau) * math.sin(wd * tau) / wd)
    for zeta in (1.0, 2.0):  # critically and over-damped: compare with fine RK4 of the ODE
        def acc(e_: float, ed_: float, zeta: float = zeta) -> float:
            return -w * w * e_ - 2 * zeta * w * ed_

        e, ed, h = -1.0, 0.0, 1e-6
        for _ in range(1000):
            k1e, k1v = ed, acc(e, ed)
            k2e, k2v = ed + h / 2 * k1v, acc(e + h / 2 * k1e, ed + h / 2 * k1v)
            k3e, k3v = ed + h / 2 * k2v, acc(e + h / 2 * k2e, ed + h / 2 * k2v)
            k4e, k4v = ed + h * k3v, acc(e + h * k3e, ed + h * k3v)
            e += h / 6 * (k1e + 2 * k2e + 2 * k3e + k4e)
            ed += h / 6 * (k1v + 2 * k2v + 2 * k3v + k4v)
        f11, _, f21, _ = spool_transition(w, zeta, 1e-3)
        assert -f11 == pytest.approx(e, abs=1e-9) and -f21 == pytest.approx(ed, rel=1e-6)


def test_end_stop_force_pushes_and_never_pulls() -> None:
    assert end_stop_force(0.1, 1.0, 0.165, 1e8, 2e4) == 0.0
    assert end_stop_force(0.166, 0.0, 0.165, 1e8, 2e4) == pytest.approx(-1e5)
    assert end_stop_force(-0.166, 0.0, 0.165, 1e8, 2e4) == pytest.approx(1e5)
    assert end_stop_force(0.1651, -1.0, 0.165, 1e8, 2e4) == 0.0  # rebounding fast: no pull
    assert end_stop_force(0.1651, 1.0, 0.165, 1e8, 2e4) == pytest.approx(-1e4 - 2e4)


def test_guard_limits_the_split() -> None:
    """At an end stop with the valve open the guard splits sub-steps, within MAX_SPLIT."""
    p = make_plant("full")
    run(p, lambda t: 10.0, 1.2)
    counting = CountingDerivative(p._f)
    p._f = counting
    p.step(10.0, DT)
    calls = counting.calls
    assert 4 * p.substeps < calls <= 4 * p.substeps * plant_mod.MAX_SPLIT
