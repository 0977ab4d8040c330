"""The physical range of each config value: a value outside it stops the load, naming the
dotted key and the range (``check_ranges``, called by ``bench.config.config_from_table``).

The ranges are those of a bench of this kind (a cylinder of a few kg to a few t, strokes of
millimetres to metres, oil and supply pressures of hydraulics), wide enough for any real one
and narrow enough that the models stay meaningful; the relations between keys (the soft
stroke limit inside the half stroke, the safe command inside the valve's range) are checked
after them.
"""

from __future__ import annotations

import math
from typing import Any

from bench.errors import ConfigError

#: VALVE_CMD.command's range in the DBC [V] (tests/bench/test_config.py holds them equal).
VALVE_COMMAND_RANGE = (-10.0, 10.0)

_CYLINDER = {
    "mass": (0.1, 1.0e4, "kg"),
    "area": (1.0e-6, 1.0, "m^2"),
    "dead_volume": (1.0e-9, 1.0, "m^3"),
    "stroke": (1.0e-3, 10.0, "m"),
    "alpha": (1.0e-6, 1.0e3, "(known flow factor; > 0: a negative one inverts the controller)"),
}
_ESTIMATES = {
    "eta": (1.0e-12, 1.0e-2, "m^3/(s*V*sqrt(Pa))"),
    "beta": (1.0e7, 1.0e11, "Pa"),
    "b": (0.0, 1.0e7, "N*s/m"),
}
#: dotted key -> (low, high, unit); both ends included.
RANGES: dict[str, tuple[float, float, str]] = {
    **{f"cylinder.{k}": v for k, v in _CYLINDER.items()},
    **{f"plant.{k}": v for k, v in _CYLINDER.items()},
    **{f"plant.{k}": v for k, v in _ESTIMATES.items()},
    "plant.ps_nominal": (1.0e5, 1.0e8, "Pa"),
    "plant.pt_nominal": (0.0, 1.0e7, "Pa"),
    "plant.valve.u_max": (0.1, 100.0, "V"),
    **{f"nominal.{k}": v for k, v in _ESTIMATES.items()},
    **{f"initial.{k}": v for k, v in _ESTIMATES.items()},
    "plant.gravity": (-100.0, 100.0, "m/s^2"),
    "plant.leakage": (0.0, 1.0e-8, "m^3/(s*Pa)"),
    "plant.cavitation_pressure": (0.0, 1.0e6, "Pa"),
    "plant.valve.natural_frequency_hz": (1.0, 1.0e5, "Hz"),
    "plant.valve.damping": (0.01, 10.0, ""),
    "loop.safe_command": (*VALVE_COMMAND_RANGE, "V (VALVE_CMD's range)"),
    # a limit beyond VALVE_CMD's range is logged as sent while the bus carries the clamp
    **{f"{law}.{gains}.u_max": (0.01, VALVE_COMMAND_RANGE[1], "V (VALVE_CMD's range)")
       for law in ("rac", "pid") for gains in ("control", "full", "bench")},
    "estimator.position_resolution": (0.0, 1.0e-2, "m"),
    "estimator.pressure_noise_std": (0.0, 1.0e7, "Pa"),
    "supervisor.tracking_limit": (1.0e-6, 1.0, "m"),
    "supervisor.pressure_min": (-1.0e6, 1.0e7, "Pa"),
    "supervisor.pressure_max": (1.0e5, 1.0e8, "Pa"),
    "supervisor.supply_min": (0.0, 1.0e8, "Pa"),
    "supervisor.freeze_u_min": (0.01, VALVE_COMMAND_RANGE[1], "V"),
}


def _get(cfg: Any, dotted: str) -> float:
    value = cfg
    for part in dotted.split("."):
        value = value[part] if isinstance(value, dict) else getattr(value, part)
    return float(value)


def check_ranges(cfg: Any, source: str) -> None:
    """Every value of ``RANGES`` inside its range, then the relations between keys."""
    for key, (lo, hi, unit) in RANGES.items():
        x = _get(cfg, key)
        if not lo <= x <= hi:
            raise ConfigError(f"{source}: {key} = {x:g} is outside {lo:g}..{hi:g} {unit}")
    half = cfg.cylinder.stroke / 2.0
    if not cfg.supervisor.position_limit < half:
        raise ConfigError(
            f"{source}: supervisor.position_limit = {cfg.supervisor.position_limit:g} m must be "
            f"inside the half stroke, < cylinder.stroke / 2 = {half:g} m")
    if not cfg.plant.pt_nominal < cfg.plant.ps_nominal:
        raise ConfigError(f"{source}: plant.pt_nominal must be below plant.ps_nominal")
    u_max = min(cfg.plant.valve.u_max, VALVE_COMMAND_RANGE[1])
    if abs(cfg.loop.safe_command) > u_max:
        raise ConfigError(f"{source}: loop.safe_command = {cfg.loop.safe_command:g} V is beyond "
                          f"the valve's +-{u_max:g} V")
    _check_finite(cfg.reference.params, "reference.params", source)


def _check_finite(value: Any, where: str, source: str) -> None:
    """Every number in a free-form table (``[reference.params]``) finite."""
    if isinstance(value, dict):
        for k, v in value.items():
            _check_finite(v, f"{where}.{k}", source)
    elif isinstance(value, list | tuple):
        for i, v in enumerate(value):
            _check_finite(v, f"{where}[{i}]", source)
    elif isinstance(value, float) and not math.isfinite(value):
        raise ConfigError(f"{source}: {where} = {value} must be finite")
