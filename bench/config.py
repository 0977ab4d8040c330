"""One TOML file into validated, frozen dataclasses; a bad file fails here, naming the key.

The shipped defaults are ``bench/data/default.toml`` (the parameter table of rac-notes). A user
file only lists what it changes: it is merged over the defaults table by table.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import math
import tomllib
import types
import typing
from collections.abc import Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from bench.config_ranges import check_ranges
from bench.errors import ConfigError
from bench.live_params import LiveParamSpec, specs_from_table
from bench.mf4log import LOG_FORMATS
from bench.supervisor import SupervisorConfig
from dbc import secoc
from dbc.bus_time import STUFFING
from rac_core.arc import ArcBounds, ArcGains, Datasheet
from rac_core.baselines import PidGains
from rac_core.estimator import EstimatorParams
from rac_core.model import CylinderModel
from rac_core.rac import RacGains
from rac_native.hints import type_hints
from sim_bus.faults import FaultSpec
from sim_bus.faults import from_config as faults_from_config
from sim_bus.fmu_plant import FmuMapping
from sim_bus.latency import VALVE_POLICIES
from sim_bus.params import PlantParams

# Gain sets: one per plant for the paper's sampled loop (offline, lockstep), and "bench" for
# real time over the bus (the real bench, or `rac sim` in real time): a command then acts a
# tick later, and the offline full-model set does not survive that (docs/tuning.md).
GAIN_SETS = ("control", "full", "bench")


@dataclass(frozen=True, slots=True)
class Estimates:
    """Physical parameter values: the controller's prior (initial estimates) or nominal data."""

    eta: float = 2.545e-7
    beta: float = 1.7e9
    b: float = 400.0

    def __post_init__(self) -> None:
        for name in ("eta", "beta", "b"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"{name} must be finite and > 0, got {v}")


@dataclass(frozen=True, slots=True)
class Bounds:
    """Projection bounds of eq. (10) as factors of the nominal thetas."""

    lower_factor: float = 0.3
    upper_factor: float = 3.0

    def __post_init__(self) -> None:
        if not 0.0 < self.lower_factor < 1.0 < self.upper_factor:
            raise ValueError("bounds need 0 < lower_factor < 1 < upper_factor")


@dataclass(frozen=True, slots=True)
class PredictorConfig:
    """Delay compensation (rac_core/predictor.py): ticks of valve lag to predict over.

    The horizon of a tick is valve_lag_ticks plus the commands still in flight, which the
    loop works out from timestamps (none offline and in lockstep).
    """

    valve_lag_ticks: int = 0
    # RK4 steps per tick; 1 is within 0.07 um and 0.008 bar of the control model over a
    # 3-tick horizon at |u| <= 9.5 V, below the sensors' 1 um and 0.01 bar steps
    substeps: int = 1

    def __post_init__(self) -> None:
        if not 0 <= self.valve_lag_ticks <= 10:
            raise ValueError("valve_lag_ticks must be within 0..10")
        if not 1 <= self.substeps <= 100:
            raise ValueError("substeps must be within 1..100")


@dataclass(frozen=True, slots=True)
class ReferenceConfig:
    """The reference trajectory: name, its parameters, and the start-up blend [s]."""

    trajectory: str = "paper-sine"
    blend_s: float = 0.0
    params: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.blend_s < 0.0:
            raise ValueError("blend_s must be >= 0")


@dataclass(frozen=True, slots=True)
class LoopConfig:
    """Sample rate and the command sent whenever the loop is not in control."""

    rate_hz: float = 1000.0
    safe_command: float = 0.0
    bus_latency_s: float = 50e-6  # frame transit, sender to receiver (predictor timeline)
    # lockstep: busy-poll the bus this long before a blocking receive (canbus.receive.recv_foreign)
    lockstep_spin_s: float = 0.002

    def __post_init__(self) -> None:
        if not 10.0 <= self.rate_hz <= 10000.0:
            raise ValueError("rate_hz must be within 10..10000")
        if not 0.0 <= self.bus_latency_s < self.dt:
            raise ValueError("bus_latency_s must be within 0..dt")
        if not 0.0 <= self.lockstep_spin_s <= 0.1:
            raise ValueError("lockstep_spin_s must be within 0..0.1 s")

    @property
    def dt(self) -> float:
        return 1.0 / self.rate_hz


@dataclass(frozen=True, slots=True)
class BusConfig:
    """Which python-can interface and channel; anything else goes to the backend as kwargs."""

    interface: str = "virtual"
    channel: str = "rac"
    bitrate: int = 1_000_000
    options: dict[str, Any] = field(default_factory=dict)


#: What ``[timing] latency`` may name instead of seconds: the timing model's latency, one tick.
LATENCY_NAMES = ("model", "tick")


@dataclass(frozen=True, slots=True)
class TimingConfig:
    """The loop's timing on the bench (docs/architecture.md "Timing"): ``bench.timing`` adds
    the parts up; ``latency`` is what offline runs and the lockstep simulator apply."""

    stuffing: str = "worst"  # bus times with the most stuff bits ("worst") or none ("nominal")
    sensor_s: float = 0.0  # sample instant to its feedback frames queued
    compute_s: float = 100e-6  # controller: last feedback frame in to its command queued
    valve_policy: str = "next-cycle"  # or "on-arrival"; next-cycle: cycles on the samples
    # offline and lockstep: sample to command at the valve [s], "model" (the sum above) or
    # "tick"; it acts then or at the next cycle (valve_policy). 0: the paper's loop
    latency: float | str = 0.0

    def __post_init__(self) -> None:
        if self.stuffing not in STUFFING:
            raise ValueError(f"stuffing must be one of {STUFFING}, not {self.stuffing!r}")
        if self.valve_policy not in VALVE_POLICIES:
            raise ValueError(f"valve_policy must be one of {VALVE_POLICIES}, "
                             f"not {self.valve_policy!r}")
        for name in ("sensor_s", "compute_s"):
            if not 0.0 <= getattr(self, name) <= 0.01:
                raise ValueError(f"{name} must be within 0..0.01 s")
        if isinstance(self.latency, str):
            if self.latency not in LATENCY_NAMES:
                raise ValueError(f"latency must be seconds or one of {LATENCY_NAMES}, "
                                 f"not {self.latency!r}")
        elif not 0.0 <= self.latency <= 0.01:
            raise ValueError("latency must be within 0..0.01 s")


#: The shipped development key (ASCII "rac-bench development key public"): everyone has it.
#: A real bench must set its own ``[secoc] key`` (docs/safety.md "Source authentication").
DEV_SECOC_KEY = "7261632d62656e636820646576656c6f706d656e74206b6579207075626c6963"


@dataclass(frozen=True, slots=True)
class SecocConfig:
    """SecOC on VALVE_CMD (docs/can.md) and the feedback (docs/safety.md): on or off, and the
    shared MAC key as hex."""

    enabled: bool = True
    key: str = DEV_SECOC_KEY  # 16..32 bytes as hex
    feedback: bool = True  # with enabled: use POS_FB / PRES_FB only when POS_FB's tag verifies

    def __post_init__(self) -> None:
        try:
            raw = bytes.fromhex(self.key)
        except ValueError:
            raise ValueError("key must be hex digits (16..32 bytes, e.g. 32 or 64 digits)"
                             ) from None
        secoc.check_key(raw)  # SecocError is a ValueError: ConfigError names [secoc]

    @property
    def key_bytes(self) -> bytes | None:
        """The key for ``Codec.load(secoc_key=...)``; None with SecOC off."""
        return bytes.fromhex(self.key) if self.enabled else None

    @property
    def development_key(self) -> bool:
        """True when SecOC is on with the shipped (public) development key."""
        return self.enabled and bytes.fromhex(self.key) == bytes.fromhex(DEV_SECOC_KEY)


@dataclass(frozen=True, slots=True)
class LogConfig:
    """[log]: the run directory's log format: log.csv, log.mf4 (docs/interop.md), or both."""

    format: str = "csv"

    def __post_init__(self) -> None:
        if self.format not in LOG_FORMATS:
            raise ValueError(f"format must be one of {LOG_FORMATS}, not {self.format!r}")


@dataclass(frozen=True, slots=True)
class BenchConfig:
    """Everything a run needs; built only through :func:`load_config`."""

    cylinder: CylinderModel
    plant: PlantParams
    nominal: Estimates
    initial: Estimates
    bounds: Bounds
    rac: dict[str, RacGains]
    pid: dict[str, PidGains]
    arc: dict[str, ArcGains]
    predictor: dict[str, PredictorConfig]
    estimator: EstimatorParams
    reference: ReferenceConfig
    loop: LoopConfig
    bus: BusConfig
    datasheet: Datasheet = field(default_factory=Datasheet)
    arc_bounds: ArcBounds = field(default_factory=ArcBounds)
    supervisor: SupervisorConfig = field(default_factory=SupervisorConfig)
    secoc: SecocConfig = field(default_factory=SecocConfig)
    timing: TimingConfig = field(default_factory=TimingConfig)
    fmu: FmuMapping = field(default_factory=FmuMapping)  # [fmu]: an FMU plant's variables
    log: LogConfig = field(default_factory=LogConfig)  # [log]: csv, mf4 or both
    faults: tuple[FaultSpec, ...] = ()  # [[faults]]: what `rac sim` injects (sim_bus/faults.py)
    live: tuple[LiveParamSpec, ...] = ()  # [live.NAME]: changeable while running (docs/panel.md)
    source: str = "defaults"

    def rac_gains(self, gain_set: str) -> RacGains:
        """Gains belong to the plant and its timing: no single set served all (rac-notes)."""
        return self.rac[gain_set]

    def pid_gains(self, gain_set: str) -> PidGains:
        return self.pid[gain_set]




_SECTIONS: dict[str, type] = {
    "cylinder": CylinderModel,
    "plant": PlantParams,
    "nominal": Estimates,
    "initial": Estimates,
    "bounds": Bounds,
    "estimator": EstimatorParams,
    "reference": ReferenceConfig,
    "loop": LoopConfig,
    "bus": BusConfig,
    "supervisor": SupervisorConfig,
    "secoc": SecocConfig,
    "datasheet": Datasheet,
    "arc_bounds": ArcBounds,
    "timing": TimingConfig,
    "fmu": FmuMapping,
    "log": LogConfig,
}
_PER_PLANT: dict[str, type] = {
    "rac": RacGains, "pid": PidGains, "arc": ArcGains, "predictor": PredictorConfig,
}


def default_toml() -> str:
    """The shipped defaults file as text."""
    return resources.files("bench").joinpath("data/default.toml").read_text(encoding="utf-8")


@functools.cache
def _default_table() -> dict[str, Any]:
    return tomllib.loads(default_toml())


def default_table() -> dict[str, Any]:
    """The shipped defaults as a table: parsed once per process (5 ms of a sweep run's 80,
    native), a copy each call that the caller may change."""
    return copy.deepcopy(_default_table())


def load_config(path: str | Path | Sequence[str | Path] | None = None) -> BenchConfig:
    """Load the defaults, merge a user file over them (several: each over the ones before,
    e.g. the bench's, then an identified plant, then tuned gains), validate everything."""
    paths = [] if path is None else [path] if isinstance(path, str | Path) else list(path)
    table = default_table()
    for p in map(Path, paths):
        try:
            user = tomllib.loads(p.read_text(encoding="utf-8"))
        except FileNotFoundError as exc:
            raise ConfigError(f"config file not found: {p}") from exc
        except UnicodeDecodeError as exc:
            raise ConfigError(f"{p}: not a text file (not UTF-8 at byte {exc.start})") from exc
        except OSError as exc:
            raise ConfigError(f"{p}: cannot read: {exc.strerror or exc}") from exc
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{p}: not valid TOML: {exc}") from exc
        table = merge_tables(table, user)
    source = " + ".join(map(str, paths)) or "defaults"
    try:
        return config_from_table(table, source)
    except ConfigError as exc:  # every message names the file
        if str(exc).startswith(source):
            raise
        raise ConfigError(f"{source}: {exc}") from exc.__cause__


def merge_tables(base: dict[str, Any], over: dict[str, Any], where: str = "") -> dict[str, Any]:
    """Recursive merge: tables merge, any other value replaces."""
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(base.get(key), dict):
            out[key] = merge_tables(base[key], value, f"{where}{key}.")
        else:
            out[key] = value
    return out


def config_from_table(table: dict[str, Any], source: str = "<table>") -> BenchConfig:
    """Validate a merged table into a :class:`BenchConfig`."""
    known = set(_SECTIONS) | set(_PER_PLANT) | {"faults", "live"}
    for key in table:
        if key not in known:
            raise ConfigError(f"{source}: unknown section [{key}]; expected one of {sorted(known)}")
    built: dict[str, Any] = {
        name: build_dataclass(cls, table.get(name, {}), name) for name, cls in _SECTIONS.items()
    }
    for name, cls in _PER_PLANT.items():
        sub = table.get(name, {})
        if not isinstance(sub, dict):
            raise ConfigError(f"[{name}] must be a table")
        for kind in sub:
            if kind not in GAIN_SETS:
                raise ConfigError(f"[{name}.{kind}]: unknown gain set; expected {GAIN_SETS}")
        built[name] = {k: build_dataclass(cls, sub.get(k, {}), f"{name}.{k}") for k in GAIN_SETS}
    faults = table.get("faults", [])
    if not isinstance(faults, list) or not all(isinstance(f, dict) for f in faults):
        raise ConfigError("[[faults]] must be an array of tables: [[faults]] name = \"drop\"")
    try:
        built["faults"] = tuple(faults_from_config(faults))
    except (ValueError, TypeError) as exc:  # FaultSpecError names the fault and the key
        raise ConfigError(f"[[faults]]: {exc}") from exc
    try:
        built["live"] = specs_from_table(table.get("live", {}))
    except ValueError as exc:
        raise ConfigError(str(exc)) from exc
    cfg = BenchConfig(source=source, **built)
    check_ranges(cfg, source)
    return cfg


RENAMED_KEYS = {"plant.supply_pressure": "plant.ps_nominal",
                "plant.tank_pressure": "plant.pt_nominal"}  # old key: its name now


def build_dataclass(cls: type, table: Any, where: str) -> Any:
    """Build a (possibly nested) frozen dataclass from a TOML table, checking every key."""
    if not isinstance(table, dict):
        raise ConfigError(f"[{where}] must be a table, got {type(table).__name__}")
    hints = type_hints(cls)  # compiled (rac_native) or not: the hints the source writes
    fields = {f.name for f in dataclasses.fields(cls) if f.init}
    kwargs: dict[str, Any] = {}
    for key, value in table.items():
        if key not in fields:
            if f"{where}.{key}" in RENAMED_KEYS:
                raise ConfigError(f"{where}.{key} is now {RENAMED_KEYS[f'{where}.{key}']}: "
                                  "rename the key (same value and unit)")
            raise ConfigError(f"{where}.{key}: unknown key; expected one of {sorted(fields)}")
        kwargs[key] = _convert(hints[key], value, f"{where}.{key}")
    try:
        return cls(**kwargs)
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"[{where}]: {exc}") from exc


def _convert(hint: Any, value: Any, where: str) -> Any:
    """Check one value against its annotation; ints are accepted where floats are expected."""
    origin = typing.get_origin(hint)
    if dataclasses.is_dataclass(hint):
        return build_dataclass(hint, value, where)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if value is None and len(args) < len(typing.get_args(hint)):
            return None
        errors = []
        for arg in args:
            try:
                return _convert(arg, value, where)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(errors[0])
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(f"{where}: must be finite, got {value!r}")
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, list):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], v, f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{where}: expected {len(args)} values, got {len(value)}")
        pairs = enumerate(zip(args, value, strict=True))
        return tuple(_convert(a, v, f"{where}[{i}]") for i, (a, v) in pairs)
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a table, got {value!r}")
        return dict(value)
    if hint is typing.Any:
        return value
    raise ConfigError(f"{where}: unsupported field type {hint!r}")
