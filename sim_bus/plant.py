"""The plant API: the ``Plant`` protocol, ``make_plant``, and the sub-step convergence study.

The integrator both models share, ``PlantBase``, lives in ``sim_bus.integrator`` (compiled in
the native build, ``rac_native``; a runtime-checkable Protocol cannot be, hence the split).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from typing import Any, Literal, Protocol, runtime_checkable

from sim_bus.integrator import (
    CROSSING_GAIN,
    MAX_SPLIT,
    STIFF_LIMIT,
    Derivative,
    PlantBase,
    PlantTruth,
    State,
    end_stop_force,
    rk4_step,
    spool_transition,
)
from sim_bus.params import PlantParams

__all__ = [
    "CROSSING_GAIN", "MAX_SPLIT", "STIFF_LIMIT", "Derivative", "Plant", "PlantBase",
    "PlantTruth", "State", "check_plant_kind", "convergence_study", "end_stop_force",
    "make_plant", "rk4_step", "run_open_loop", "spool_transition", "study_command",
]


@runtime_checkable
class Plant(Protocol):
    """The contract of ``docs/architecture.md``; both plants implement it."""

    t: float

    def reset(self, y0: float = 0.0) -> None: ...
    def step(self, u: float, dt: float) -> None: ...
    def measure(self) -> tuple[float, float, float, float, float]: ...
    def truth(self) -> PlantTruth: ...
    def set_param(self, name: str, value: float) -> None: ...


#: The plant models ``make_plant`` builds (and any ``fmu:FILE.fmu``).
PLANT_KINDS = ("full", "control")


def check_plant_kind(kind: str) -> str:
    """``kind`` if ``make_plant`` takes it (one of PLANT_KINDS, or fmu:FILE.fmu); ValueError."""
    if kind in PLANT_KINDS or (kind.startswith("fmu:") and kind.endswith(".fmu")):
        return kind
    raise ValueError(f"plant must be one of {', '.join(PLANT_KINDS)} or fmu:FILE.fmu, "
                     f"not {kind!r}")


def make_plant(kind: str = "full", params: PlantParams | None = None,
               seed: int = 0, substeps: int | None = None, fmu: Any = None) -> PlantBase:
    """Build a plant: 'full' (full nonlinear model), 'control' (the paper's model, eqs. 1-4),
    or 'fmu:FILE.fmu' (an FMI 2.0 co-simulation FMU through the ``FmuMapping`` ``fmu``,
    ``sim_bus.fmu_plant``; fmpy is loaded only then).

    substeps: RK4 sub-steps per 1 ms (None: the model's DEFAULT_SUBSTEPS from the study in
    docs/plant.md); seed: sensor noise seed.
    """
    if kind.startswith("fmu:"):
        from sim_bus.fmu_plant import FmuPlant

        return FmuPlant(kind[4:], fmu, params, seed=seed)  # type: ignore[return-value]
    from sim_bus.control_model import ControlModelPlant
    from sim_bus.full_model import FullModelPlant

    classes: dict[str, type[PlantBase]] = {"full": FullModelPlant, "control": ControlModelPlant}
    if kind not in classes:
        raise ValueError(f"unknown plant kind {kind!r}; expected 'full' or 'control'")
    return classes[kind](params, seed=seed, substeps=substeps)


def study_command(t: float) -> float:
    """Valve command of the convergence study [V]: 3 V sine at 10 rad/s, then steps.

    0-0.5 s: 3*sin(10 t) (what tracking the reference needs); 0.5-1.0 s: steps of
    +2, -2, +4, -1, 0 V every 0.1 s (excite the valve and the hydraulic mode).
    """
    if t < 0.5:
        return 3.0 * math.sin(10.0 * t)
    return (2.0, -2.0, 4.0, -1.0, 0.0)[min(4, int((t - 0.5) * 10.0))]


def run_open_loop(kind: Literal["full", "control"], substeps: int, duration: float,
                  command: Callable[[float], float] = study_command, dt: float = 1e-3,
                  params: PlantParams | None = None) -> list[PlantTruth]:
    """Truth at every tick of an open-loop run driven by ``command(t)`` (ZOH over dt)."""
    plant = make_plant(kind, params, substeps=substeps)
    out = [plant.truth()]
    for k in range(round(duration / dt)):
        plant.step(command(k * dt), dt)
        out.append(plant.truth())
    return out


def convergence_study(
    kind: Literal["full", "control"], substeps: Iterable[int] = (1, 2, 3, 4, 5, 6, 8, 10),
    reference: int = 200, duration: float = 1.0, split: float = 0.5,
    params: PlantParams | None = None,
) -> list[tuple[int, float, float, float, float]]:
    """Error against a fine reference run, per sub-step count, on ``study_command``.

    Returns rows (substeps, max |y - y_ref| before ``split`` [m] (the sine), max |y - y_ref|
    from ``split`` on [m] (the steps), RMS |y - y_ref| [m], max |p1 - p1_ref| [Pa]), sampled at
    the 1 ms ticks. The reference is the same integrator with ``reference`` sub-steps per ms.
    """
    ref = run_open_loop(kind, reference, duration, params=params)
    k_split = round(split / 1e-3) + 1
    rows = []
    for n in substeps:
        run = run_open_loop(kind, n, duration, params=params)
        dy = [abs(a.y - b.y) for a, b in zip(run, ref, strict=True)]
        dp = max(abs(a.p1 - b.p1) for a, b in zip(run, ref, strict=True))
        rows.append((n, max(dy[:k_split]), max(dy[k_split:], default=0.0),
                     math.sqrt(sum(e * e for e in dy) / len(dy)), dp))
    return rows
