"""The closed loop in virtual time: plant, sensors, estimator, controller and reference.

No bus and no clock: one call of :func:`run_offline` steps everything 1 ms at a time, as fast
as the machine allows, and is deterministic for a given config and seed.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field
from typing import Any

import rac_native
from bench.config import GAIN_SETS, BenchConfig
from bench.config_ranges import RANGES
from bench.control_step import CONTROLLERS, ControlStep
from bench.dither import Dither
from bench.errors import ConfigError
from bench.logfile import LOG_COLUMNS, TickLog
from dbc.codec import Codec
from sim_bus.diverged import PlantDiverged, check_finite
from sim_bus.latency import VALVE_POLICIES, DelayedCommand, applied_latency
from sim_bus.params import PlantParams
from sim_bus.plant import check_plant_kind, make_plant

STATE_MODES = ("full", "estimated")


@dataclass(frozen=True, slots=True)
class RunSpec:
    """What to run: the choices of `rac simulate`."""

    plant: str = "full"
    controller: str = "rac"
    state: str = "estimated"
    trajectory: str | None = None
    duration: float = 10.0
    seed: int = 0
    bus_frames: bool = False  # pass samples and commands through the CAN frames' resolution
    changes: tuple[tuple[float, str, float], ...] = ()  # (t [s], plant parameter, value)
    latency: float = 0.0  # [s] each command reaches the valve this long after its sample
    valve_policy: str = "on-arrival"  # ... and acts then, or at the next sample ("next-cycle")
    gains: str | None = None  # gain set (bench.config.GAIN_SETS); None: the plant's
    # added to the command (identification, `rac excite`): (amplitude [V], frequency [Hz],
    # phase [rad]) per component; the log's u is the command the valve was sent
    dither: tuple[tuple[float, float, float], ...] = ()

    def __post_init__(self) -> None:
        try:
            check_plant_kind(self.plant)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        for name, allowed in (
            ("controller", CONTROLLERS),
            ("state", STATE_MODES),
        ):
            if getattr(self, name) not in allowed:
                raise ConfigError(f"{name} must be one of {allowed}, not {getattr(self, name)!r}")
        if not self.duration > 0.0:
            raise ConfigError("duration must be > 0")
        if not 0.0 <= self.latency < 1.0:  # the tick's bound is run_offline's (it knows dt)
            raise ConfigError(f"latency must be >= 0 s and short, not {self.latency}")
        if self.valve_policy not in VALVE_POLICIES:
            raise ConfigError(f"valve_policy must be one of {VALVE_POLICIES}, "
                              f"not {self.valve_policy!r}")
        if self.gains is not None and self.gains not in GAIN_SETS:
            raise ConfigError(f"gains must be one of {GAIN_SETS}, not {self.gains!r}")
        if not math.isfinite(self.duration):
            raise ConfigError("duration must be finite")
        names = PlantParams.param_names()
        for t, name, value in self.changes:  # fail before anything runs, not at time t
            if name not in names:
                raise ConfigError(f"--change: unknown plant parameter {name!r}; one of {names}")
            if not 0.0 <= t < self.duration:  # NaN too
                raise ConfigError(f"--change {t:g}:{name}={value:g}: the time must be within "
                                  f"the run, 0 <= t < {self.duration:g} s")
            try:  # the value's range: the parameter's own check (> 0, finite, ...)
                PlantParams().with_value(name, value)
            except ValueError as exc:
                raise ConfigError(f"--change {t:g}:{name}={value:g}: {exc}") from None
            lo, hi, unit = RANGES.get(f"plant.{name}", (-math.inf, math.inf, ""))
            if not lo <= value <= hi:
                raise ConfigError(f"--change {t:g}:{name}={value:g}: outside {lo:g}..{hi:g} "
                                  f"{unit}")


@dataclass
class RunResult:
    """The log of a run plus what the report needs to judge it."""

    log: TickLog
    truth: dict[str, float | None]
    extra: dict[str, Any] = field(default_factory=dict)


def run_offline(
    cfg: BenchConfig,
    spec: RunSpec,
    progress: bool = False,
    lean: bool = False,
) -> RunResult:
    """Run the closed loop for spec.duration seconds of virtual time.

    lean: a sweep's run: the true acceleration and flows are not evaluated (one plant
    derivative fewer per tick; a_true is NaN in the log, y_true and v_true are logged) and the
    divergence check sees y and v (a pressure that went non-finite shows in v a tick later).
    Only with the estimated state; the other columns are those of a full run, bit for bit.

    Raises ``PlantDiverged`` (its ``partial``: the ``RunResult`` of the ticks before, with
    ``extra["diverged"]``) at the first tick whose true state is not finite.
    """
    dt = cfg.loop.dt
    n = round(spec.duration / dt)
    try:
        plant = make_plant(spec.plant, cfg.plant, seed=spec.seed, fmu=cfg.fmu)
    except ValueError as exc:  # FmuError: an FMU that does not fit, named
        raise ConfigError(str(exc)) from exc
    tr0 = plant.truth()
    has_v = not math.isnan(tr0.v)
    if spec.state == "full" and (math.isnan(tr0.v) or math.isnan(tr0.a)):
        raise ConfigError(f"--state full needs the true velocity and acceleration: {spec.plant} "
                          "gives none ([fmu] velocity, acceleration)")
    lean = lean and spec.state != "full" and hasattr(plant, "state")
    plant_state = plant.state if lean else None
    nan = math.nan
    meas = plant.measure()  # tick 0's sample: the blend starts from it, as on the bus
    gains = spec.gains or default_gains(spec.plant)
    step = ControlStep(cfg, spec.controller, gains, meas[0], spec.trajectory,
                       latency_s=spec.latency)
    try:
        acting = applied_latency(spec.latency, spec.valve_policy, dt)
        delay = DelayedCommand(acting, dt)  # latency 0: plant.step(u, dt) exactly
    except ValueError as exc:
        raise ConfigError(str(exc)) from exc
    full_state = spec.state == "full"
    frames = BusFrames(Codec.load(), dt) if spec.bus_frames else None
    log = TickLog(n, LOG_COLUMNS)
    append = log.append
    bar = _Progress(n) if progress else None
    t0 = time.perf_counter()
    changes = sorted(spec.changes)
    dither = Dither(spec.dither)
    dithering = bool(dither)
    # no latency and no frames (a sweep's run): the plant steps under the command itself
    # (DelayedCommand.step does exactly that then), without two calls between
    direct = plant.step if acting == 0.0 and frames is None else None
    isfinite = math.isfinite
    for k in range(n):
        while changes and changes[0][0] <= k * dt + 1e-12:  # robustness studies (set_param)
            _, name, value = changes.pop(0)
            plant.set_param(name, value)
        if k:
            meas = plant.measure()
        if frames is not None:
            meas = frames.feedback(k, meas)
        ym, p1m, p2m, psm, ptm = meas
        if plant_state is not None:
            x_true = plant_state()
            ty = x_true[0]
            tv = x_true[1]
            ta = nan
            if not isfinite(ty + tv):
                try:
                    check_finite(k, k * dt, y=ty, v=tv)
                except PlantDiverged as exc:
                    raise _diverged(exc, _result(cfg, spec, plant, step, gains, acting, log,
                                                 t0)) from None
        else:
            tr = plant.truth()
            ty, tv, ta = tr.y, tr.v, tr.a
            v = tv if has_v else 0.0  # an FMU may give no true velocity (nan by design)
            if not isfinite(ty + v + tr.p1 + tr.p2 + tr.ps):
                try:
                    check_finite(k, k * dt, y=ty, v=v, p1=tr.p1, p2=tr.p2, ps=tr.ps)
                except PlantDiverged as exc:  # with the ticks before it
                    raise _diverged(exc, _result(cfg, spec, plant, step, gains, acting, log,
                                                 t0)) from None
        if full_state:
            u = step(k * dt, ym, (tr.p1, tr.p2, tr.ps, tr.pt), (tr.y, tr.v, tr.a))
        else:
            u = step(k * dt, ym, (p1m, p2m, psm, ptm))
        rec = step.record
        if dithering:
            u += dither(k * dt)
            rec = rec._replace(u=u)
        append((*rec[:-1], *rec.telemetry, ty, tv, ta))
        try:
            if direct is not None:
                direct(u, dt)
            else:
                delay.step(plant, u if frames is None else frames.command(u))
        except ArithmeticError as exc:  # an overflow in the physics: diverged too
            err = PlantDiverged(k + 1, (k + 1) * dt, f"{type(exc).__name__}: {exc}")
            raise _diverged(err, _result(cfg, spec, plant, step, gains, acting, log, t0)) from exc
        if bar is not None and (k & 1023) == 0:
            bar.update(k)
    if bar is not None:
        bar.close(n)
    return _result(cfg, spec, plant, step, gains, acting, log, t0)


def _diverged(err: PlantDiverged, partial: RunResult) -> PlantDiverged:
    partial.extra["diverged"] = str(err)
    err.partial = partial
    return err


def _result(cfg: BenchConfig, spec: RunSpec, plant: Any, step: ControlStep, gains: str,
            acting: float, log: TickLog, t0: float) -> RunResult:
    """The run's result from what it logged (all of it, or the ticks before a divergence)."""
    wall = time.perf_counter() - t0
    if getattr(plant, "KIND", "") == "fmu":  # its parameters are the FMU's, unknown here
        plant.close()
        truth: dict[str, float | None] = dict.fromkeys(("eta", "beta", "b"))
    else:
        params = plant.params  # as the plant ran: after any --change
        truth = {"eta": params.eta, "beta": params.beta, "b": params.b}
    extra = {
        "plant": spec.plant,
        "controller": spec.controller,
        "gains": gains,
        "latency_s": spec.latency,
        "valve_policy": spec.valve_policy,
        "latency_acting_s": acting,
        "state": spec.state,
        "trajectory": spec.trajectory or cfg.reference.trajectory,
        "duration_s": spec.duration,
        "seed": spec.seed,
        "config": cfg.source,
        "wall_time_s": wall,
        "real_time_factor": spec.duration / wall if wall > 0 else float("inf"),
        "build": rac_native.describe(),
        "controller_report": step.controller.report(),
        "estimate_bounds": step.controller.bounds(),
    }
    return RunResult(log, truth, extra)


def default_gains(plant: str) -> str:
    """The gain set of a plant: its own; an FMU plant takes the full model's (it stands for a
    real bench, as the full model does)."""
    return plant if plant in GAIN_SETS else "full"


class BusFrames:
    """What the bus does to the numbers: each sample and command through its frame and back.

    With it an offline run sees what `rac run` sees over the bus in lockstep (the frames'
    resolution, the tank pressure held between its slower frames), so the two can be compared
    sample for sample, as long as the values stay inside the DBC's ranges: outside them the
    simulator node flags the frame OUT_OF_RANGE, which the supervisor stops on, while this
    only clamps.
    """

    def __init__(self, codec: Codec, dt: float) -> None:
        self.codec = codec
        self.rx = codec.receiver()
        self.tank_every = max(1, round(codec.frame("PRES_TANK_FB").cycle_time / dt))
        self.pt = float("nan")
        self._clamps = {n: codec.frame(n).clamps for n in ("POS_FB", "PRES_FB", "PRES_TANK_FB")}

    def _through(self, name: str, signals: dict[str, float]) -> dict:
        for key, lo, hi in self._clamps[name]:  # the node clamps to the DBC range, as here
            if key in signals:
                signals[key] = min(max(signals[key], lo), hi)
        return self.rx.decode(self.codec.encode(name, signals)).signals

    def feedback(self, k: int, meas: tuple[float, ...]) -> tuple[float, ...]:
        y, p1, p2, ps, pt = meas
        if k % self.tank_every == 0:
            self.pt = self._through("PRES_TANK_FB", {"tank_status": 0, "pt": pt})["pt"]
        pos = self._through("POS_FB", {"pos_status": 0, "position": y, "pos_tag": 0})
        pres = self._through("PRES_FB", {"pres_status": 0, "p1": p1, "p2": p2, "ps": ps})
        return pos["position"], pres["p1"], pres["p2"], pres["ps"], self.pt

    def command(self, u: float) -> float:
        return self.rx.decode(self.codec.encode_valve_command(u)).signals["command"]


class _Progress:
    """A one-line progress bar on stderr, shown only once a run takes more than ~2 s."""

    def __init__(self, total: int) -> None:
        self.total = total
        self.start = time.perf_counter()
        self.shown = False

    def update(self, k: int) -> None:
        elapsed = time.perf_counter() - self.start
        if elapsed < 2.0:
            return
        self.shown = True
        frac = k / self.total
        eta_s = elapsed * (1.0 - frac) / frac if frac > 0 else 0.0
        bar = "#" * int(30 * frac)
        sys.stderr.write(f"\r[{bar:<30}] {100 * frac:5.1f}%  {eta_s:5.1f} s left ")
        sys.stderr.flush()

    def close(self, k: int) -> None:
        if self.shown:
            self.update(k)
            sys.stderr.write("\n")
