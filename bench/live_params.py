"""Parameters changed while the loop runs: the config's ``[live]`` table, checked and ramped.

``[live.NAME]`` declares a parameter an operator may change (``rac ctl set NAME=VALUE``, the
panel): its bounds ``min``/``max`` and ``ramp_s``, how long a change takes while RUNNING
(0: at once). Two kinds of name:

- ``gain.FIELD``: the field of the running controller's gains (``controller.gains``, a frozen
  dataclass, replaced with ``dataclasses.replace``); a controller without that field answers
  UNKNOWN_PARAM. The gain moves linearly from the old to the new value over ``ramp_s``.
- ``ref.offset`` [m]: added to the reference, moved by a C^3 smoothstep over ``ramp_s`` with
  its derivatives added to v_d, a_d, j_d (the controllers' feed-forward needs jerk), so a
  change never steps the reference. A run that starts with an offset ramps it in from 0.

A request (``ParamVerifier``: PARAM_SET authenticated) is decided on the tick that receives
it: refused outside READY and RUNNING (WRONG_STATE), outside its bounds (OUT_OF_BOUNDS), unknown
(UNKNOWN_PARAM); each decision is one row of ``log`` (tick, time, state, name, requested,
result, value after) and a PARAM_ACK. In READY the value is kept and applied when RUNNING
starts (a new controller: no ramp needed for a gain). The per-tick cost with nothing to do
is one attribute test (``busy``).
"""

from __future__ import annotations

import csv
import dataclasses
import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

from dbc.enums import ControllerState, ParamResult

REF_OFFSET = "ref.offset"
GAIN_PREFIX = "gain."
MAX_PARAMS = 16  # PARAM_SET.param is 4 bits
_TAKES = frozenset({ControllerState.READY, ControllerState.RUNNING})
Reference = Callable[[float], tuple[float, float, float, float]]


@dataclass(frozen=True, slots=True)
class LiveParamSpec:
    """One ``[live.NAME]`` entry: what may change, within what bounds, how fast."""

    name: str
    min: float
    max: float
    ramp_s: float = 0.0

    def __post_init__(self) -> None:
        if not (self.name == REF_OFFSET or (self.name.startswith(GAIN_PREFIX)
                and len(self.name) > len(GAIN_PREFIX))):
            raise ValueError(f"live parameter {self.name!r}: expected {REF_OFFSET!r} or "
                             f"'{GAIN_PREFIX}FIELD'")
        if not (math.isfinite(self.min) and math.isfinite(self.max) and self.min <= self.max):
            raise ValueError(f"live parameter {self.name!r}: needs finite min <= max")
        if not (math.isfinite(self.ramp_s) and self.ramp_s >= 0.0):
            raise ValueError(f"live parameter {self.name!r}: ramp_s must be >= 0")


def specs_from_table(table: Any) -> tuple[LiveParamSpec, ...]:
    """``[live]`` (a table of tables) into specs sorted by name: PARAM_SET's index order."""
    if not isinstance(table, dict):
        raise ValueError("[live] must be a table of [live.NAME] tables")
    out = []
    for name in sorted(table):
        entry = table[name]
        if not isinstance(entry, dict):
            raise ValueError(f"[live.{name}] must be a table (min, max, ramp_s)")
        # TOML keys with dots are nested tables: [live.gain.k1] -> {"gain": {"k1": ...}}
        if name == "gain" or (name == "ref" and "offset" in entry):
            for sub in sorted(entry):
                out.append(_spec(f"{name}.{sub}", entry[sub]))
        else:
            out.append(_spec(name, entry))
    if len(out) > MAX_PARAMS:
        raise ValueError(f"[live] declares {len(out)} parameters; PARAM_SET carries {MAX_PARAMS}")
    return tuple(sorted(out, key=lambda s: s.name))


def _spec(name: str, entry: Any) -> LiveParamSpec:
    if not isinstance(entry, dict):
        raise ValueError(f"[live.{name}] must be a table (min, max, ramp_s)")
    unknown = set(entry) - {"min", "max", "ramp_s"}
    if unknown or not {"min", "max"} <= set(entry):
        raise ValueError(f"[live.{name}]: needs min and max (and ramp_s), not {sorted(entry)}")
    try:
        return LiveParamSpec(name, float(entry["min"]), float(entry["max"]),
                             float(entry.get("ramp_s", 0.0)))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"[live.{name}]: {exc}") from None


def smoothstep7(tau: float) -> tuple[float, float, float, float]:
    """s(tau) = 35 tau^4 - 84 tau^5 + 70 tau^6 - 20 tau^7 and its first three derivatives
    (0 and 1 with s', s'', s''' = 0 at both ends: C^3 joins), tau clamped to [0, 1]."""
    if tau <= 0.0:
        return 0.0, 0.0, 0.0, 0.0
    if tau >= 1.0:
        return 1.0, 0.0, 0.0, 0.0
    t2 = tau * tau
    t3 = t2 * tau
    s = t3 * tau * (35.0 - 84.0 * tau + 70.0 * t2 - 20.0 * t3)
    d1 = t3 * (140.0 - 420.0 * tau + 420.0 * t2 - 140.0 * t3)
    d2 = t2 * (420.0 - 1680.0 * tau + 2100.0 * t2 - 840.0 * t3)
    d3 = tau * (840.0 - 5040.0 * tau + 8400.0 * t2 - 4200.0 * t3)
    return s, d1, d2, d3


class _Ramp:
    """From ``a`` at ``t0`` to ``b`` over ``T`` seconds (T = 0: b at once)."""

    __slots__ = ("T", "a", "b", "t0")

    def __init__(self, a: float, b: float, t0: float, T: float) -> None:
        self.a, self.b, self.t0, self.T = a, b, t0, T

    def done(self, t: float) -> bool:
        return t >= self.t0 + self.T

    def linear(self, t: float) -> float:
        if self.T <= 0.0 or t >= self.t0 + self.T:
            return self.b
        return self.a + (self.b - self.a) * max(0.0, t - self.t0) / self.T

    def smooth(self, t: float) -> tuple[float, float, float, float]:
        if self.T <= 0.0:
            return self.b, 0.0, 0.0, 0.0
        s, d1, d2, d3 = smoothstep7((t - self.t0) / self.T)
        d, T = self.b - self.a, self.T
        return self.a + d * s, d * d1 / T, d * d2 / (T * T), d * d3 / (T * T * T)


class OffsetReference:
    """The reference plus the live offset (``ref.offset``) and its derivatives."""

    __slots__ = ("ramp", "ref")

    def __init__(self, ref: Reference, ramp: _Ramp) -> None:
        self.ref, self.ramp = ref, ramp

    def __call__(self, t: float) -> tuple[float, float, float, float]:
        y, v, a, j = self.ref(t)
        o, o1, o2, o3 = self.ramp.smooth(t)
        return y + o, v + o1, a + o2, j + o3


class Decision(NamedTuple):
    """One request's decision: a row of ``params.csv``."""

    tick: int
    t: float
    state: str  # the supervisor's, when it came
    name: str  # the parameter's (``#i`` for an index beyond the list)
    requested: float
    result: str  # ``ParamResult``'s name
    value: float  # the parameter's target after it


LOG_COLUMNS = Decision._fields


class LiveParams:
    """The controller's live parameters: requests in, decisions, ramps, the log."""

    def __init__(self, specs: tuple[LiveParamSpec, ...], defaults: dict[str, float]) -> None:
        self.specs = specs
        self.index = {s.name: i for i, s in enumerate(specs)}
        # the target value of each parameter (a gain's: the configured one until changed)
        self.values: dict[str, float] = {s.name: defaults.get(s.name, math.nan) for s in specs}
        self.log: list[Decision] = []
        self._pending: list[tuple[ParamResult, int, float]] = []
        self._gain_ramps: dict[str, _Ramp] = {}
        self._offset = _Ramp(0.0, self.values.get(REF_OFFSET, 0.0) or 0.0, 0.0, 0.0)
        self.busy = False  # a request to decide or a gain ramp to advance

    def request(self, verdict: tuple[ParamResult, int, float]) -> None:
        """An authenticated (or refused) PARAM_SET, decided on the next ``tick``."""
        self._pending.append(verdict)
        self.busy = True

    def attach(self, step: Any, t: float) -> None:
        """A new control step (a run starts at t): the current values into its controller, the
        offset ramped in from 0."""
        self._gain_ramps.clear()
        ctl = step.controller
        for name, value in self.values.items():
            if name.startswith(GAIN_PREFIX) and math.isfinite(value):
                _set_gain(ctl, name[len(GAIN_PREFIX):], value)
        if REF_OFFSET in self.index:
            spec = self.specs[self.index[REF_OFFSET]]
            self._offset = _Ramp(0.0, self.values[REF_OFFSET], t, spec.ramp_s)
            step.reference = OffsetReference(step.reference, self._offset)
        self.busy = bool(self._pending)

    def tick(self, k: int, t: float, state: ControllerState, step: Any
             ) -> list[tuple[int, ParamResult, float]]:
        """Decide the pending requests and advance the ramps; returns (index, result, value)
        for each decision (the loop sends PARAM_ACK)."""
        out = []
        for result, i, value in self._pending:
            out.append(self._decide(k, t, state, step, result, i, value))
        self._pending.clear()
        if self._gain_ramps and step is not None:
            ctl = step.controller
            for field, ramp in list(self._gain_ramps.items()):
                _set_gain(ctl, field, ramp.linear(t))
                if ramp.done(t):
                    del self._gain_ramps[field]
        self.busy = bool(self._gain_ramps)
        return out

    def _decide(self, k: int, t: float, state: ControllerState, step: Any,
                result: ParamResult, i: int, value: float) -> tuple[int, ParamResult, float]:
        name = self.specs[i].name if 0 <= i < len(self.specs) else f"#{i}"
        if result is ParamResult.ACCEPTED:
            result = self._check(state, step, i, value)
        if result is ParamResult.ACCEPTED:
            self._apply(t, state, step, self.specs[i], value)
        after = self.values.get(name, math.nan)
        self.log.append(Decision(k, t, state.name, name, value, result.name, after))
        return i, result, after

    def _check(self, state: ControllerState, step: Any, i: int, value: float) -> ParamResult:
        if not 0 <= i < len(self.specs):
            return ParamResult.UNKNOWN_PARAM
        spec = self.specs[i]
        if not math.isfinite(value):
            return ParamResult.NOT_FINITE
        if state not in _TAKES:
            return ParamResult.WRONG_STATE
        if not spec.min <= value <= spec.max:
            return ParamResult.OUT_OF_BOUNDS
        if spec.name.startswith(GAIN_PREFIX) and step is not None and not hasattr(
                step.controller.gains, spec.name[len(GAIN_PREFIX):]):
            return ParamResult.UNKNOWN_PARAM
        return ParamResult.ACCEPTED

    def _apply(self, t: float, state: ControllerState, step: Any, spec: LiveParamSpec,
               value: float) -> None:
        name = spec.name
        running = state is ControllerState.RUNNING and step is not None
        ramp_s = spec.ramp_s if running else 0.0
        if name == REF_OFFSET:
            now = self._offset.smooth(t)[0] if running else value
            self._offset.a, self._offset.b, self._offset.t0, self._offset.T = (
                now, value, t, ramp_s)
        elif running:
            field = name[len(GAIN_PREFIX):]
            old = float(getattr(step.controller.gains, field))
            self._gain_ramps[field] = _Ramp(old, value, t, ramp_s)
        self.values[name] = value

    def write(self, out_dir: str | Path) -> Path | None:
        """``params.csv`` in the run's directory: every decision so far (none: no file),
        replaced whole in one rename, so a run killed at any point leaves a readable one."""
        if not self.log:
            return None
        path = Path(out_dir) / "params.csv"
        tmp = path.with_name(".params.csv.tmp")
        with tmp.open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(LOG_COLUMNS)
            for d in self.log:
                w.writerow([d.tick, f"{d.t:.6f}", d.state, d.name, repr(d.requested), d.result,
                            repr(d.value)])
        os.replace(tmp, path)
        return path


def _set_gain(controller: Any, field: str, value: float) -> None:
    gains = controller.gains
    if hasattr(gains, field):
        controller.gains = dataclasses.replace(gains, **{field: value})


def default_values(specs: tuple[LiveParamSpec, ...], gains: Any) -> dict[str, float]:
    """The starting value of each parameter: the gain set's field, 0 for the offset."""
    out = {}
    for s in specs:
        if s.name == REF_OFFSET:
            out[s.name] = 0.0
        else:
            v = getattr(gains, s.name[len(GAIN_PREFIX):], math.nan)
            out[s.name] = float(v) if isinstance(v, int | float) else math.nan
    return out


def gains_for(cfg: Any, controller: str, gain_set: str) -> Any:
    """The gain set a controller kind starts from (``bench.control_step.build_controller``'s)."""
    if controller == "pid":
        return cfg.pid[gain_set]
    if controller == "arc":
        return cfg.arc[gain_set]
    return cfg.rac[gain_set]
