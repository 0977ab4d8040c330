"""sim_bus.full_model: series orifice + block flow, volume balance, supply line, valve."""

from __future__ import annotations

import itertools
import math
import random

import pytest

from rac_core.model import BAR
from sim_bus.full_model import make_derivative, series_orifice_flow, supply_equilibrium
from sim_bus.params import PlantParams
from sim_bus.plant import PlantTruth, make_plant

P = PlantParams()
RL, RT = P.block.laminar, P.block.turbulent
GA = P.eta * P.alpha


def run(p, command, seconds: float, dt: float) -> list[PlantTruth]:
    out = [p.truth()]
    for k in range(round(seconds / dt)):
        p.step(command(k * dt), dt)
        out.append(p.truth())
    return out


def test_series_flow_solves_the_path_equation() -> None:
    rng = random.Random(1)
    for _ in range(200):
        g = GA * rng.uniform(1e-4, 10.0)
        dp = rng.choice((-1, 1)) * 10 ** rng.uniform(-2, 7)
        q = series_orifice_flow(g, dp, RL, RT)
        total = (1 / g**2 + RT) * q * abs(q) + RL * q  # orifice + pipe
        assert total == pytest.approx(dp, rel=1e-9)
        assert series_orifice_flow(g, -dp, RL, RT) == -q


def test_series_flow_is_regular_at_zero_opening_and_zero_drop() -> None:
    assert series_orifice_flow(0.0, 35 * BAR, RL, RT) == 0.0
    assert series_orifice_flow(GA * 10, 0.0, RL, RT) == 0.0
    g = GA * 1e-9  # nearly closed: the orifice alone limits the flow, Q -> g*sqrt(dp)
    assert series_orifice_flow(g, 35 * BAR, RL, RT) == pytest.approx(g * math.sqrt(35 * BAR))
    # nearly no drop: the laminar pipe term limits it, Q -> dp/Rl
    assert series_orifice_flow(GA * 10, 1e-3, RL, RT) == pytest.approx(1e-3 / RL, rel=1e-6)


def test_derivative_flows_are_the_series_flow() -> None:
    f = make_derivative(P)
    p1, p2, ps, pt = 30 * BAR, 40 * BAR, 69 * BAR, 1.2 * BAR
    for x in (3.0, -2.0):
        d = f(0.01, 0.05, p1, p2, ps, pt, x, 2)
        g = GA * abs(x)
        if x > 0:
            assert d[10] == pytest.approx(series_orifice_flow(g, ps - p1, RL, RT), rel=1e-14)
            assert d[11] == pytest.approx(-series_orifice_flow(g, p2 - pt, RL, RT), rel=1e-14)
        else:
            assert d[10] == pytest.approx(-series_orifice_flow(g, p1 - pt, RL, RT), rel=1e-14)
            assert d[11] == pytest.approx(series_orifice_flow(g, ps - p2, RL, RT), rel=1e-14)
    d = f(0.0, 0.0, p1, p2, ps, pt, 0.0, 2)
    assert d[10] == d[11] == d[12] == d[13] == 0.0  # critically centred: closed at x = 0


def volume_balance(trs: list[PlantTruth], beta: float) -> list[tuple[float, float, float]]:
    """Chamber 1, cumulative at every sample: (integral of net inflow, integral of V/beta*dp,
    S*(y - y0)) [m^3] (trapezoid rule)."""
    v0 = P.cylinder().v0
    dt = trs[1].t - trs[0].t
    inflow = compress = 0.0
    out = [(0.0, 0.0, 0.0)]
    for a, b in itertools.pairwise(trs):
        inflow += 0.5 * dt * ((a.q1 - a.q_leak) + (b.q1 - b.q_leak))
        compress += 0.5 * (2 * v0 + P.area * (a.y + b.y)) / beta * (b.p1 - a.p1)
        out.append((inflow, compress, P.area * (b.y - trs[0].y)))
    return out


def test_volume_balance_of_chamber_one() -> None:
    """Integrated q1 = S*dy + V/beta*dp (eq. (2)), with motion, a stop and a pressure build-up."""
    p = make_plant("full")
    p.reset(0.164)  # 1 mm from the stop: drive into it (p1 -> ps), then away
    trs = run(p, lambda t: 3.0 if t < 0.15 else -3.0 * math.cos(10 * (t - 0.15)), 0.4, 1e-4)
    bal = volume_balance(trs, P.beta)
    scale = max(abs(b[0]) for b in bal)
    assert trs[1500].p1 > 65 * BAR and bal[1500][1] > 0.3 * bal[1500][2]  # compressibility matters
    for inflow, compress, motion in bal[::100]:
        assert inflow == pytest.approx(compress + motion, abs=2e-5 * scale)


def test_volume_balance_holds_through_cavitation() -> None:
    """A 100 kg load stopped by closing the valve cavitates chamber 1; mass is conserved."""
    params = PlantParams(mass=100.0)
    p = make_plant("full", params)
    trs = run(p, lambda t: -10.0 if t < 0.15 else 0.0, 0.4, 1e-4)
    assert max(tr.void_volume for tr in trs) > 1e-8  # cavitated...
    assert trs[-1].void_volume == 0.0  # ...and the void collapsed again
    assert min(tr.p1 for tr in trs) == params.cavitation_pressure
    inflow, compress, motion = volume_balance(trs, params.beta)[-1]
    assert inflow == pytest.approx(compress + motion, rel=1e-4)


def test_supply_sags_under_demand_and_recovers() -> None:
    p = make_plant("full")
    opened = run(p, lambda t: 10.0, 0.3, 1e-3)
    assert min(tr.ps for tr in opened) < 69 * BAR  # > 1 bar: 20x the sensor noise
    assert opened[-1].q_supply > 10 * 1e-3 / 60  # about 12 L/min through the block
    closed = run(p, lambda t: 0.0, 0.6, 1e-3)
    assert closed[-1].ps == pytest.approx(70 * BAR, abs=0.05 * BAR)
    assert max(tr.ps for tr in opened + closed) <= 70 * BAR + 1.0


def test_relief_caps_a_setting_above_it() -> None:
    params = PlantParams(ps_nominal=90 * BAR)
    ps0 = supply_equilibrium(params)
    assert ps0 == pytest.approx(85 * BAR)  # relief passing the full pump flow
    p = make_plant("full", params)
    assert p.truth().ps == ps0
    assert run(p, lambda t: 0.0, 0.1, 1e-3)[-1].ps == pytest.approx(ps0, rel=1e-12)


def test_valve_is_second_order_and_saturates() -> None:
    w, z = 2 * math.pi * 150.0, 0.7
    wd = w * math.sqrt(1 - z * z)
    p = make_plant("full")
    for k in range(1, 20):
        p.step(5.0, 1e-3)
        t = k * 1e-3
        exact = 5.0 * (1 - math.exp(-z * w * t) * (math.cos(wd * t) + z / math.sqrt(1 - z * z)
                                                    * math.sin(wd * t)))
        assert p.truth().spool == pytest.approx(exact, abs=1e-9)
    p = make_plant("full")
    spools = [tr.spool for tr in run(p, lambda t: 10.0, 0.02, 1e-4)]
    assert max(spools) == 10.0  # the 4.6 % overshoot is clipped at the spool's stop
