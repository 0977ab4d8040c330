"""The closed loop in virtual time: plant, sensors, estimator, controller and reference.

No bus and no clock: one call of :func:`run_offline` steps everything 1 ms at a time, as fast
as the machine allows, and is deterministic for a given config and seed.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from bench.config import BenchConfig
from bench.errors import ConfigError
from bench.logfile import LOG_COLUMNS, TickLog
from rac_core.baselines import PidController
from rac_core.estimator import StateEstimator
from rac_core.model import physical_from_theta
from rac_core.rac import RacController, ThetaBounds
from rac_core.model import theta_from_physical
from rac_core.trajectory import StartupBlend, make_trajectory
from sim_bus.plant import make_plant

PLANTS = ("full", "control")
CONTROLLERS = ("rac", "pid", "nominal")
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

    def __post_init__(self) -> None:
        for name, allowed in (
            ("plant", PLANTS),
            ("controller", CONTROLLERS),
            ("state", STATE_MODES),
        ):
            if getattr(self, name) not in allowed:
                raise ConfigError(f"{name} must be one of {allowed}, not {getattr(self, name)!r}")
        if not self.duration > 0.0:
            raise ConfigError("duration must be > 0")


@dataclass
class RunResult:
    """The log of a run plus what the report needs to judge it."""

    log: TickLog
    truth: dict[str, float]
    extra: dict[str, Any] = field(default_factory=dict)


def build_controller(cfg: BenchConfig, kind: str, plant_kind: str) -> Any:
    """The RAC, the nominal (non-adaptive) law or the PID baseline, from the config."""
    m = cfg.cylinder
    if kind == "pid":
        return PidController(cfg.pid_gains(plant_kind), m)
    gains = cfg.rac_gains(plant_kind)
    if kind == "nominal":
        gains = gains.__class__(**{**_fields(gains), "adapt": False})
    nominal = theta_from_physical(cfg.nominal.eta, cfg.nominal.beta, cfg.nominal.b, m)
    bounds = ThetaBounds.around(nominal, cfg.bounds.lower_factor, cfg.bounds.upper_factor)
    theta0 = theta_from_physical(cfg.initial.eta, cfg.initial.beta, cfg.initial.b, m)
    return RacController(
        m, gains, bounds, theta0,
        supply_nominal=cfg.plant.supply_pressure, tank_nominal=cfg.plant.tank_pressure,
    )


def build_reference(cfg: BenchConfig, name: str | None, y0: float) -> Callable:
    """The configured trajectory, blended in from the measured start position."""
    rc = cfg.reference
    traj = make_trajectory(name or rc.trajectory, **rc.params.get(name or rc.trajectory, {}))
    if rc.blend_s > 0.0:
        traj = StartupBlend(traj, y0, rc.blend_s)
    return traj


def _fields(obj: Any) -> dict[str, Any]:
    return {name: getattr(obj, name) for name in obj.__slots__}


def run_offline(
    cfg: BenchConfig,
    spec: RunSpec,
    progress: bool = False,
) -> RunResult:
    """Run the closed loop for spec.duration seconds of virtual time."""
    dt = cfg.loop.dt
    n = int(round(spec.duration / dt))
    plant = make_plant(spec.plant, cfg.plant, seed=spec.seed)
    y0 = plant.measure()[0]
    ctrl = build_controller(cfg, spec.controller, spec.plant)
    ctrl.reset(y0)
    est = StateEstimator(cfg.estimator, cfg.cylinder, dt)
    est.reset(y0)
    traj = build_reference(cfg, spec.trajectory, y0)
    full_state = spec.state == "full"
    m = cfg.cylinder
    log = TickLog(n, LOG_COLUMNS)
    append = log.append
    bar = _Progress(n) if progress else None
    t0 = time.perf_counter()
    for k in range(n):
        t = k * dt
        ym, p1m, p2m, psm, ptm = plant.measure()
        tr = plant.truth()
        if full_state:
            x = (tr.y, tr.v, tr.a)
            p = (tr.p1, tr.p2, tr.ps, tr.pt)
        else:
            x = est.update(ym, p1m, p2m, dt)
            p = (p1m, p2m, psm, ptm)
        ref = traj(t)
        u = ctrl.update(ref, x, p, dt)
        sigma, th1, th2, th3 = ctrl.telemetry()
        if th2 == th2 and th2 > 0.0:  # baselines report nan thetas
            eta_h, beta_h, b_h = physical_from_theta(th1, th2, th3, m)
            est.set_damping(b_h)
        else:
            eta_h = beta_h = b_h = float("nan")
        append((
            t, ref[0], x[0], ref[1], x[1], ref[2], x[2], u, p[0], p[1], p[2], p[3],
            sigma, th1, th2, th3, eta_h, beta_h, b_h, tr.y, tr.v, tr.a,
        ))
        plant.step(u, dt)
        if bar is not None and (k & 1023) == 0:
            bar.update(k)
    wall = time.perf_counter() - t0
    if bar is not None:
        bar.close(n)
    pp = cfg.plant
    truth = {"eta": pp.eta, "beta": pp.beta, "b": pp.b}
    extra = {
        "plant": spec.plant,
        "controller": spec.controller,
        "state": spec.state,
        "trajectory": spec.trajectory or cfg.reference.trajectory,
        "duration_s": spec.duration,
        "seed": spec.seed,
        "config": cfg.source,
        "wall_time_s": wall,
        "real_time_factor": spec.duration / wall if wall > 0 else float("inf"),
    }
    return RunResult(log, truth, extra)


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
