"""sim_bus.params: defaults (rac-notes table), dict overrides, validation, dotted names."""

from __future__ import annotations

import dataclasses

import pytest

from rac_core.model import BAR, CylinderModel
from sim_bus.params import (
    L_PER_MIN,
    BlockParams,
    FrictionParams,
    ParamError,
    PlantParams,
    SensorParams,
)


def test_defaults_are_the_notes_table() -> None:
    p = PlantParams()
    assert (p.mass, p.area, p.dead_volume, p.stroke) == (17.0, 1.0e-3, 3.5e-5, 0.33)
    assert (p.eta, p.alpha, p.beta, p.b) == (2.545e-7, 0.085, 1.7e9, 400.0)
    assert (p.ps_nominal, p.pt_nominal) == (70 * BAR, 1 * BAR)
    assert (p.valve.natural_frequency_hz, p.valve.damping, p.valve.u_max) == (150.0, 0.7, 10.0)
    assert (p.block.laminar, p.block.turbulent) == (1e9, 6e13)
    f = p.friction
    assert (f.coulomb, f.static, f.stribeck_velocity, f.tanh_velocity) == (30.0, 45.0, 5e-3, 5e-4)
    assert p.leakage == 2e-13
    assert (p.end_stops.stiffness, p.end_stops.damping) == (1e8, 2e4)
    assert p.sensors.position_resolution == 1e-6
    assert p.sensors.pressure_noise_std == pytest.approx(0.05 * BAR)
    assert p.supply_line.pump_flow_max == pytest.approx(30 * L_PER_MIN)
    assert p.gravity == 0.0  # horizontal cylinder


def test_block_gives_one_plus_six_bar_at_six_litres_per_minute() -> None:
    b = BlockParams()
    q = 6 * L_PER_MIN
    assert b.laminar * q == pytest.approx(1 * BAR)
    assert b.turbulent * q * q == pytest.approx(6 * BAR)


def test_cylinder_matches_controller_model() -> None:
    assert PlantParams().cylinder() == CylinderModel()
    assert PlantParams().cylinder().c == pytest.approx(0.2)


def test_from_dict_applies_nested_overrides() -> None:
    p = PlantParams.from_dict(
        {"beta": 1.2e9, "friction": {"coulomb": 20}, "block": BlockParams(scale=2)})
    assert p.beta == 1.2e9
    assert p.friction == FrictionParams(coulomb=20.0)
    assert p.block.scale == 2.0
    assert isinstance(p.friction.coulomb, float)
    assert PlantParams.from_dict({}) == PlantParams()


@pytest.mark.parametrize(
    ("overrides", "needle"),
    [
        ({"bta": 1.0}, "'bta'"),
        ({"friction": {"colomb": 1.0}}, "'friction.colomb'"),
        ({"sensors": {"noise": 1.0}}, "'sensors.noise'"),
        ({"friction": 3.0}, "'friction'"),
        ({"beta": {"x": 1}}, "'beta'"),
        ({"beta": "fast"}, "beta"),
        ({"beta": True}, "beta"),
        ({"beta": -1.0}, "beta"),
        ({"beta": float("nan")}, "beta"),
        ({"ps_nominal": 0.5 * BAR}, "ps_nominal"),
    ],
)
def test_from_dict_rejects_bad_input_naming_the_key(overrides: dict, needle: str) -> None:
    with pytest.raises(ParamError, match=needle):
        PlantParams.from_dict(overrides)


def test_replace_validates() -> None:
    with pytest.raises(ParamError, match="mass"):
        dataclasses.replace(PlantParams(), mass=0.0)
    with pytest.raises(ParamError, match="pressure_noise_std"):
        SensorParams(pressure_noise_std=-1.0)


def test_dotted_names() -> None:
    p = PlantParams()
    names = PlantParams.param_names()
    assert "beta" in names and "friction.coulomb" in names and "block.scale" in names
    assert "friction" not in names
    q = p.with_value("friction.coulomb", 10).with_value("beta", 1e9)
    assert q.get("friction.coulomb") == 10.0 and q.beta == 1e9 and p.friction.coulomb == 30.0
    for bad in ("nope", "friction", "friction.nope", "beta.x"):
        with pytest.raises(ParamError, match=f"'{bad}'"):
            p.with_value(bad, 1.0)
        with pytest.raises(ParamError, match=f"'{bad}'"):
            p.get(bad)
    with pytest.raises(ParamError, match="coulomb"):
        p.with_value("friction.coulomb", -1.0)
