"""Parameters of the TRUE plant (what the simulator integrates, not what the controller knows).

Defaults are the table in ``shared/docs/rac-notes.md``; values that table does not give (supply
line, tank line, cavitation floor) are chosen and justified field by field below and in
``docs/plant.md``. Everything is SI (Pa, m, m^3, s, N, V); pressures are absolute.

Every dataclass is frozen (slots), validates itself in ``__post_init__`` (so
``dataclasses.replace`` validates too) and can be built from a plain dict of overrides with
``from_dict``; unknown keys raise :class:`ParamError` naming the key. Nested groups take a
nested dict: ``PlantParams.from_dict({"beta": 1.2e9, "friction": {"coulomb": 20.0}})``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar, Self

from rac_core.model import BAR, CylinderModel

L_PER_MIN = 1.0e-3 / 60.0  # m^3/s per L/min


class ParamError(ValueError):
    """A bad parameter: unknown name, wrong type or out-of-range value (the message names it)."""


class _Params:
    """Mixin: validation, ``from_dict`` and dotted-path access shared by all parameter groups."""

    __slots__ = ()
    _POSITIVE: ClassVar[tuple[str, ...]] = ()  # fields that must be > 0
    _NONNEGATIVE: ClassVar[tuple[str, ...]] = ()  # fields that must be >= 0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            value = getattr(self, f.name)
            if isinstance(value, _Params):
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ParamError(f"{self._who(f.name)}: expected a number, got {value!r}")
            if not math.isfinite(value):
                raise ParamError(f"{self._who(f.name)}: must be finite, got {value!r}")
            object.__setattr__(self, f.name, float(value))
        for name in self._POSITIVE:
            if getattr(self, name) <= 0.0:
                raise ParamError(f"{self._who(name)}: must be > 0, got {getattr(self, name)}")
        for name in self._NONNEGATIVE:
            if getattr(self, name) < 0.0:
                raise ParamError(f"{self._who(name)}: must be >= 0, got {getattr(self, name)}")

    def _who(self, name: str) -> str:
        return f"{type(self).__name__}.{name}"

    @classmethod
    def from_dict(cls, overrides: Mapping[str, Any], _prefix: str = "") -> Self:
        """Defaults with ``overrides`` applied; a nested group takes a dict or an instance."""
        defaults = cls()  # type: ignore[call-arg]
        names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
        kwargs: dict[str, Any] = {}
        for key, value in overrides.items():
            if key not in names:
                raise ParamError(f"{cls.__name__}: unknown key '{_prefix}{key}' "
                                 f"(valid: {', '.join(sorted(names))})")
            default = getattr(defaults, key)
            if isinstance(default, _Params) and isinstance(value, Mapping):
                value = type(default).from_dict(value, f"{_prefix}{key}.")
            elif isinstance(default, _Params) and not isinstance(value, type(default)):
                raise ParamError(f"{cls.__name__}: '{_prefix}{key}' must be a table of "
                                 f"{type(default).__name__} fields, got {value!r}")
            elif not isinstance(default, _Params) and isinstance(value, (Mapping, _Params)):
                raise ParamError(f"{cls.__name__}: '{_prefix}{key}' is a number, got {value!r}")
            kwargs[key] = value
        return cls(**kwargs)

    @classmethod
    def param_names(cls) -> tuple[str, ...]:
        """All leaf parameters as dotted names, e.g. ``('mass', ..., 'friction.coulomb', ...)``."""
        out: list[str] = []
        defaults = cls()  # type: ignore[call-arg]
        for f in dataclasses.fields(cls):  # type: ignore[arg-type]
            value = getattr(defaults, f.name)
            if isinstance(value, _Params):
                out.extend(f"{f.name}.{sub}" for sub in type(value).param_names())
            else:
                out.append(f.name)
        return tuple(out)

    def _check_name(self, name: str) -> None:
        if name not in type(self).param_names():
            raise ParamError(f"{type(self).__name__}: unknown parameter '{name}' "
                             f"(valid: {', '.join(type(self).param_names())})")

    def get(self, name: str) -> float:
        """Value of the dotted parameter ``name``; :class:`ParamError` if there is none."""
        self._check_name(name)
        value: Any = self
        for part in name.split("."):
            value = getattr(value, part)
        return value

    def with_value(self, name: str, value: float) -> Self:
        """A copy with the dotted parameter ``name`` set to ``value`` (validated)."""
        self._check_name(name)
        head, _, rest = name.partition(".")
        if rest:
            value = getattr(self, head).with_value(rest, value)
        return dataclasses.replace(self, **{head: value})  # type: ignore[type-var]


@dataclass(frozen=True, slots=True)
class ValveParams(_Params):
    """Servo-valve: 2nd-order spool in volts-equivalent (full model only), command saturation.

    natural_frequency_hz: spool natural frequency (150 Hz: close to the 159 Hz hydraulic mode,
    so the valve lag matters, see rac-notes); damping: zeta; u_max: command and spool
    saturation [V].
    """

    natural_frequency_hz: float = 150.0
    damping: float = 0.7
    u_max: float = 10.0
    _POSITIVE: ClassVar[tuple[str, ...]] = ("natural_frequency_hz", "damping", "u_max")


@dataclass(frozen=True, slots=True)
class BlockParams(_Params):
    """Intermediate block: one pipe per side, dp = Rl*Q + Rt*Q*|Q|, in series with the orifice.

    laminar: Rl [Pa*s/m^3]; turbulent: Rt [Pa*s^2/m^6] (1 + 6 bar at 6 L/min);
    scale: multiplies both (robustness studies: 0.5 = half the block drop). Must stay > 0:
    the pipe's laminar term bounds the path conductance at zero flow (see full_model).
    """

    laminar: float = 1.0e9
    turbulent: float = 6.0e13
    scale: float = 1.0
    _POSITIVE: ClassVar[tuple[str, ...]] = ("laminar", "scale")
    _NONNEGATIVE: ClassVar[tuple[str, ...]] = ("turbulent",)


@dataclass(frozen=True, slots=True)
class SupplyLineParams(_Params):
    """Power unit and supply line (full model; the setting is ``PlantParams.ps_nominal``).

    Pressure-compensated pump: flow = pump_flow_max * clip((setting - ps)/compensator_droop, 0, 1),
    i.e. zero flow at the setting (dead-head) and full flow ``compensator_droop`` below it.
    30 L/min exceeds the valve's 24 L/min rating (the block limits no-load demand to about
    12 L/min), so the pump saturates only in extreme cases; the sag under demand is the
    compensator droop (5 bar over full flow, a typical few-percent regulation), filtered by the
    accumulator. Relief valve (safety, above the compensator): cracks at relief_pressure and
    passes the full pump flow relief_override higher (linear). Accumulator (gas-charged, on the
    valve manifold): accumulator_volume of gas at accumulator_precharge, polytropic
    accumulator_exponent (1.4: fast cycles are adiabatic); precharge 45 bar = 0.9 x a 50 bar
    minimum working pressure (the usual bladder rule), 1 L: between 70 and 50 bar it delivers
    0.2 L, the valve's rated 24 L/min for 0.5 s. line_volume: oil in hose and manifold [m^3]
    (compressed with beta).
    """

    pump_flow_max: float = 30.0 * L_PER_MIN
    compensator_droop: float = 5.0 * BAR
    relief_pressure: float = 80.0 * BAR
    relief_override: float = 5.0 * BAR
    accumulator_volume: float = 1.0e-3
    accumulator_precharge: float = 45.0 * BAR
    accumulator_exponent: float = 1.4
    line_volume: float = 0.5e-3
    _POSITIVE: ClassVar[tuple[str, ...]] = (
        "pump_flow_max", "compensator_droop", "relief_pressure", "relief_override",
        "accumulator_precharge", "accumulator_exponent", "line_volume",
    )
    _NONNEGATIVE: ClassVar[tuple[str, ...]] = ("accumulator_volume",)


@dataclass(frozen=True, slots=True)
class TankLineParams(_Params):
    """Return line from the valve's T port to the reservoir (at ``PlantParams.pt_nominal``).

    resistance: laminar return resistance [Pa*s/m^3] (hose + return filter + cooler), 2e8 gives
    1 bar at 30 L/min, a clean return filter's typical drop. compliance: lumped capacitance
    [m^3/Pa] of the low-pressure hose with entrained air (1e-11, i.e. 1 L at an effective bulk
    modulus of 1e8 Pa); it gives the return pressure a ~2 ms lag and keeps that node non-stiff.
    """

    resistance: float = 2.0e8
    compliance: float = 1.0e-11
    _POSITIVE: ClassVar[tuple[str, ...]] = ("resistance", "compliance")


@dataclass(frozen=True, slots=True)
class FrictionParams(_Params):
    """Dry friction (viscous b is ``PlantParams.b``): Coulomb, static (Stribeck peak), velocities.

    Full model: F = (coulomb + (static - coulomb)*exp(-(v/v_s)^2))*tanh(v/v_t) with
    v_s = stribeck_velocity, v_t = tanh_velocity; control model (the paper's h, eq. (1)):
    F = coulomb*tanh(v/v_t). Both smooth at v = 0.
    """

    coulomb: float = 30.0
    static: float = 45.0
    stribeck_velocity: float = 5.0e-3
    tanh_velocity: float = 0.5e-3
    _POSITIVE: ClassVar[tuple[str, ...]] = ("stribeck_velocity", "tanh_velocity")
    _NONNEGATIVE: ClassVar[tuple[str, ...]] = ("coulomb", "static")


@dataclass(frozen=True, slots=True)
class EndStopParams(_Params):
    """End stops at y = +-stroke/2: spring stiffness [N/m] and damping [N*s/m] while in contact."""

    stiffness: float = 1.0e8
    damping: float = 2.0e4
    _POSITIVE: ClassVar[tuple[str, ...]] = ("stiffness",)
    _NONNEGATIVE: ClassVar[tuple[str, ...]] = ("damping",)


@dataclass(frozen=True, slots=True)
class SensorParams(_Params):
    """Sensors: position quantisation [m] (0 = none) and noise [m], pressure noise std [Pa]."""

    position_resolution: float = 1.0e-6
    position_noise_std: float = 0.0
    pressure_noise_std: float = 0.05 * BAR
    _NONNEGATIVE: ClassVar[tuple[str, ...]] = (
        "position_resolution", "position_noise_std", "pressure_noise_std",
    )


@dataclass(frozen=True, slots=True)
class PlantParams(_Params):
    """The true plant. Top level: cylinder, fluid, valve coefficient, pressures, leakage.

    mass [kg], area S [m^2], dead_volume VD per side [m^3], stroke l [m] (eq. (2));
    eta, alpha: flow coefficients of eqs. (3)-(4) (eta*alpha lumped, see rac-notes);
    beta: bulk modulus [Pa] (eq. (2)); b: viscous friction [N*s/m] (eq. (1));
    gravity: acceleration of gravity along +y [m/s^2] (the M*g of eq. (1)); 0 = horizontal;
    ps_nominal: supply pressure, the paper's pp of eq. (4) (control model) / pump compensator
    setting (full model); pt_nominal: tank pressure, pT (control model) / reservoir pressure
    (full model); measured, they are the DBC's ``ps`` and ``pt``;
    leakage: cross-piston leakage coefficient [m^3/(s*Pa)] (full model);
    cavitation_pressure: absolute pressure floor where the oil cavitates (0.1 bar: dissolved
    air comes out well below atmospheric; method in ``sim_bus.plant`` and docs/plant.md).
    """

    mass: float = 17.0
    area: float = 1.0e-3
    dead_volume: float = 3.5e-5
    stroke: float = 0.33
    eta: float = 2.545e-7
    alpha: float = 0.085
    beta: float = 1.7e9
    b: float = 400.0
    gravity: float = 0.0
    ps_nominal: float = 70.0 * BAR
    pt_nominal: float = 1.0 * BAR
    leakage: float = 2.0e-13
    cavitation_pressure: float = 0.1 * BAR
    valve: ValveParams = field(default_factory=ValveParams)
    block: BlockParams = field(default_factory=BlockParams)
    supply_line: SupplyLineParams = field(default_factory=SupplyLineParams)
    tank_line: TankLineParams = field(default_factory=TankLineParams)
    friction: FrictionParams = field(default_factory=FrictionParams)
    end_stops: EndStopParams = field(default_factory=EndStopParams)
    sensors: SensorParams = field(default_factory=SensorParams)
    _POSITIVE: ClassVar[tuple[str, ...]] = (
        "mass", "area", "dead_volume", "stroke", "eta", "alpha", "beta",
        "ps_nominal", "pt_nominal", "cavitation_pressure",
    )
    _NONNEGATIVE: ClassVar[tuple[str, ...]] = ("b", "leakage")

    def __post_init__(self) -> None:
        _Params.__post_init__(self)
        if self.ps_nominal <= self.pt_nominal:
            raise ParamError("PlantParams: ps_nominal must exceed pt_nominal")

    def cylinder(self) -> CylinderModel:
        """The known-geometry part as the controller's :class:`CylinderModel` (same numbers)."""
        return CylinderModel(mass=self.mass, area=self.area, dead_volume=self.dead_volume,
                             stroke=self.stroke, alpha=self.alpha)
