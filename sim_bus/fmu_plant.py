"""Any FMI 2.0 co-simulation FMU as the plant (fmpy), through the config's ``[fmu]`` mapping.

``FmuMapping`` says which FMU variable is the valve command (input) and which are the position,
the chamber, supply and tank pressures (outputs; velocity and acceleration optional), each with
its unit; ``FmuPlant`` implements the ``Plant`` protocol on it: ``step(u, dt)`` sets the command
and calls ``doStep`` ``steps_per_tick`` times over dt, ``measure`` passes the outputs through
our seeded sensor model (the FMU gives the true state). An FMU that does not fit (no such
variable, wrong causality or unit, model exchange only, FMI 1.0 or 3.0, no binary for this
platform) raises ``FmuError`` naming what is missing, before anything runs.

fmpy is imported only here, when an FMU plant is built: the 1 kHz path's own plants never load
it (``pip install -e '.[fmu]'`` brings it).
"""

from __future__ import annotations

import contextlib
import math
import shutil
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar
from xml.etree import ElementTree

from sim_bus.integrator import PlantTruth
from sim_bus.params import ParamError, PlantParams
from sim_bus.sensors import SensorModel

EXTRA = "pip install -e '.[fmu]'"
PREFIX = "fmu:"
NAN = math.nan

#: unit -> (quantity, factor to SI). Pressures are absolute, as the bench's.
UNITS: dict[str, tuple[str, float]] = {
    "V": ("voltage", 1.0), "mV": ("voltage", 1e-3),
    "m": ("length", 1.0), "mm": ("length", 1e-3), "um": ("length", 1e-6),
    "m/s": ("velocity", 1.0), "mm/s": ("velocity", 1e-3),
    "m/s2": ("acceleration", 1.0), "m/s^2": ("acceleration", 1.0),
    "mm/s2": ("acceleration", 1e-3),
    "Pa": ("pressure", 1.0), "kPa": ("pressure", 1e3), "bar": ("pressure", 1e5),
    "MPa": ("pressure", 1e6),
}
#: mapping field -> (quantity it must be, required)
SIGNALS: dict[str, tuple[str, bool]] = {
    "command": ("voltage", True), "position": ("length", True),
    "p1": ("pressure", True), "p2": ("pressure", True), "ps": ("pressure", True),
    "pt": ("pressure", True), "velocity": ("velocity", False),
    "acceleration": ("acceleration", False),
}


class FmuError(ValueError):
    """An FMU that cannot serve as the plant, or a mapping that does not fit it."""


@dataclass(frozen=True, slots=True)
class FmuSignal:
    """One FMU variable: its name in the FMU ("" = not mapped) and its unit (``UNITS``)."""

    name: str = ""
    unit: str = ""

    def __post_init__(self) -> None:
        if self.name and self.unit not in UNITS:
            raise ValueError(f"unit {self.unit!r} of {self.name!r}: expected one of "
                             f"{', '.join(UNITS)}")


@dataclass(frozen=True, slots=True)
class FmuMapping:
    """``[fmu]``: the bench's signals as the FMU's variables (defaults: ``rac fmu export``'s).

    start_position: the FMU parameter set to the reset position [its position unit] ("": none);
    parameters: start values set before initialisation (FMU name -> number, the FMU's units);
    steps_per_tick: ``doStep`` calls per ``step(u, dt)`` (the FMU's step is dt / this).
    """

    command: FmuSignal = FmuSignal("u", "V")
    position: FmuSignal = FmuSignal("y", "m")
    p1: FmuSignal = FmuSignal("p1", "Pa")
    p2: FmuSignal = FmuSignal("p2", "Pa")
    ps: FmuSignal = FmuSignal("ps", "Pa")
    pt: FmuSignal = FmuSignal("pt", "Pa")
    velocity: FmuSignal = FmuSignal("v", "m/s")
    acceleration: FmuSignal = FmuSignal("a", "m/s2")
    start_position: str = "y0"
    parameters: dict[str, float] = field(default_factory=dict)
    steps_per_tick: int = 1

    def __post_init__(self) -> None:
        for name, (quantity, required) in SIGNALS.items():
            sig = getattr(self, name)
            if required and not sig.name:
                raise ValueError(f"{name}: the FMU variable must be named")
            if sig.name and UNITS[sig.unit][0] != quantity:
                raise ValueError(f"{name}: unit {sig.unit!r} is not a {quantity}")
        for key, value in self.parameters.items():
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ValueError(f"parameters.{key}: expected a number, got {value!r}")
        if not 1 <= self.steps_per_tick <= 1000:
            raise ValueError("steps_per_tick must be within 1..1000")


def _fmpy() -> Any:
    try:
        import fmpy
    except ImportError:
        raise FmuError(f"an FMU plant needs fmpy: {EXTRA}") from None
    return fmpy


def fmi_version(path: Path) -> str:
    """The ``fmiVersion`` of the FMU's modelDescription.xml (read before fmpy parses it: its
    parsers differ per version); FmuError when there is none."""
    try:
        with zipfile.ZipFile(path) as z:
            root = ElementTree.fromstring(z.read("modelDescription.xml"))
    except (zipfile.BadZipFile, KeyError, ElementTree.ParseError) as exc:
        raise FmuError(f"{path}: not an FMU (a zip with a modelDescription.xml): {exc}") from None
    return root.get("fmiVersion", "unknown")


def check_fmu(path: Path, mapping: FmuMapping) -> tuple[Any, dict[str, int]]:
    """The FMU's model description and the value reference of every mapped variable; FmuError
    naming the first thing that does not fit."""
    fmpy = _fmpy()
    if not path.is_file():
        raise FmuError(f"{path}: no such FMU file")
    version = fmi_version(path)
    if version != "2.0":
        raise FmuError(f"{path}: FMI {version}; the plant takes FMI 2.0 co-simulation")
    try:
        md = fmpy.read_model_description(str(path), validate=False)
    except Exception as exc:  # bad XML, missing attributes, ...
        raise FmuError(f"{path}: not a readable FMU: {exc}") from None
    if md.coSimulation is None:
        raise FmuError(f"{path}: model exchange only; the plant needs an FMI 2.0 "
                       "co-simulation FMU (export it with a solver, as co-simulation)")
    platforms = fmpy.supported_platforms(str(path))
    if fmpy.platform not in platforms:
        raise FmuError(f"{path}: no binary for this platform ({fmpy.platform}); it has "
                       f"{', '.join(platforms) or 'none'}")
    by_name = {v.name: v for v in md.modelVariables}
    refs: dict[str, int] = {}
    for field_name in SIGNALS:
        sig: FmuSignal = getattr(mapping, field_name)
        if not sig.name:
            continue
        var = by_name.get(sig.name)
        if var is None:
            raise FmuError(f"{path}: no variable {sig.name!r} for [fmu] {field_name} (it has "
                           f"{', '.join(sorted(by_name)) or 'none'})")
        want = "input" if field_name == "command" else "output"
        if var.type != "Real" or var.causality != want:
            raise FmuError(f"{path}: {sig.name!r} ([fmu] {field_name}) is a {var.causality} "
                           f"{var.type}; expected a Real {want}")
        declared = var.unit or (var.declaredType.unit if var.declaredType is not None else None)
        if declared and declared != sig.unit:
            raise FmuError(f"{path}: {sig.name!r} is in {declared!r}, the mapping says "
                           f"{sig.unit!r} ([fmu] {field_name}.unit)")
        refs[field_name] = var.valueReference
    for name in ([mapping.start_position] if mapping.start_position else []) + list(
            mapping.parameters):
        var = by_name.get(name)
        if var is None or var.type != "Real" or var.causality != "parameter":
            key = "start_position" if name == mapping.start_position else "parameters"
            raise FmuError(f"{path}: no Real parameter {name!r} ([fmu] {key})")
        refs[name] = var.valueReference
    return md, refs


class FmuPlant:
    """The ``Plant`` protocol over an FMI 2.0 co-simulation FMU (docs/interop.md)."""

    KIND: ClassVar[str] = "fmu"
    OUTPUTS: ClassVar[tuple[str, ...]] = ("position", "velocity", "acceleration", "p1", "p2",
                                          "ps", "pt")

    def __init__(self, path: str | Path, mapping: FmuMapping | None = None,
                 params: PlantParams | None = None, seed: int = 0) -> None:
        self.path = Path(path)
        self.mapping = mapping or FmuMapping()
        self._md, self._refs = check_fmu(self.path, self.mapping)
        self.params = params if params is not None else PlantParams()  # the sensors', the stroke
        self.sensors = SensorModel(self.params.sensors, seed=seed)
        m = self.mapping
        self._u_scale = UNITS[m.command.unit][1]
        mapped = [(n, getattr(m, n)) for n in self.OUTPUTS if getattr(m, n).name]
        self._out_names = [n for n, _ in mapped]
        self._out_refs = [self._refs[n] for n, _ in mapped]
        self._out_scale = [UNITS[s.unit][1] for _, s in mapped]
        self._dir = _fmpy().extract(str(self.path))
        self._fmu: Any = None
        self._variable_step = bool(self._md.coSimulation.canHandleVariableCommunicationStepSize)
        self._h: float | None = None  # the one step an FMU without variable steps was given
        self.t = 0.0
        self.reset()

    @property
    def name(self) -> str:
        return f"{PREFIX}{self.path}"

    def _instantiate(self, y0: float) -> None:
        from fmpy.fmi2 import FMU2Slave

        if self._fmu is not None:
            self._fmu.terminate()
            self._fmu.freeInstance()
        md = self._md
        fmu = FMU2Slave(guid=md.guid, unzipDirectory=self._dir,
                        modelIdentifier=md.coSimulation.modelIdentifier,
                        instanceName="rac_plant")
        fmu.instantiate()
        fmu.setupExperiment(startTime=0.0)
        m = self.mapping
        starts = dict(m.parameters)
        if m.start_position:
            starts[m.start_position] = y0 / UNITS[m.position.unit][1]
        if starts:
            fmu.setReal([self._refs[k] for k in starts], [float(v) for v in starts.values()])
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        self._fmu = fmu
        self._read()

    def _read(self) -> None:
        values = self._fmu.getReal(self._out_refs)
        out = dict.fromkeys(self.OUTPUTS, NAN)
        for name, value, scale in zip(self._out_names, values, self._out_scale, strict=True):
            out[name] = value * scale
        self._y, self._v, self._a = out["position"], out["velocity"], out["acceleration"]
        self._p = (out["p1"], out["p2"], out["ps"], out["pt"])

    def reset(self, y0: float = 0.0) -> None:
        """A new FMU instance at rest at y0 (through ``start_position``), t = 0, sensors
        reseeded."""
        half = 0.5 * self.params.stroke
        if not -half <= y0 <= half:
            raise ValueError(f"y0 = {y0} m is outside the stroke +-{half} m")
        if y0 != 0.0 and not self.mapping.start_position:
            raise FmuError(f"{self.path}: a start at {y0} m needs [fmu] start_position")
        self._u = 0.0
        self.t = 0.0
        self.sensors.reset()
        self._instantiate(y0)

    def step(self, u: float, dt: float) -> None:
        """Hold u [V] over dt: set the command, ``doStep`` ``steps_per_tick`` times."""
        u = float(u)
        if u != u:
            raise ValueError("command u is NaN")
        fmu = self._fmu
        self._u = u
        fmu.setReal([self._refs["command"]], [u / self._u_scale])
        n = self.mapping.steps_per_tick
        h = dt / n
        if not self._variable_step:
            if self._h is None:
                self._h = h
            elif h != self._h:  # a tick split where the acting command changes
                raise FmuError(f"{self.path}: takes one communication step size only "
                               f"({self._h:g} s), asked for {h:g} s (a latency that splits "
                               "the tick needs canHandleVariableCommunicationStepSize)")
        t = self.t
        for i in range(n):
            status = fmu.doStep(currentCommunicationPoint=t + i * h, communicationStepSize=h)
            if status:  # fmpy raises on error; fmi2Discard and the like land here
                raise FmuError(f"{self.path}: doStep at t = {t + i * h:g} s returned {status}")
        self.t = t + dt
        self._read()

    def measure(self) -> tuple[float, float, float, float, float]:
        """(y, p1, p2, ps, pt) through the seeded sensor model [m, Pa]."""
        return self.sensors.measure(self._y, *self._p)

    def truth(self) -> PlantTruth:
        """The FMU's outputs; what it does not give (velocity unmapped, spool, flows) is NaN."""
        p1, p2, ps, pt = self._p
        return PlantTruth(self.t, self._y, self._v, self._a, p1, p2, ps, pt, NAN, NAN, NAN,
                          NAN, NAN, NAN, NAN, NAN, NAN)

    def set_param(self, name: str, value: float) -> None:
        """Not offered: an FMU's parameters are fixed once it is initialised."""
        raise ParamError(f"the FMU plant {self.path.name} takes no parameter change "
                         f"({name!r}): set its start values in [fmu] parameters")

    def close(self) -> None:
        """Free the instance and the extracted files."""
        if self._fmu is not None:
            self._fmu.terminate()
            self._fmu.freeInstance()
            self._fmu = None
        shutil.rmtree(self._dir, ignore_errors=True)

    def __del__(self) -> None:
        with contextlib.suppress(Exception):  # at shutdown the library may be gone already
            self.close()
