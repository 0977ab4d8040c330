"""One control tick, the same offline and on the bus: estimate, reference, control law, record.

Building the pieces from the config lives here too, so `rac simulate` and `rac run` cannot
drift apart.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from collections.abc import Callable

from bench.config import BenchConfig
from bench.errors import ConfigError
from bench.tick_record import TickRecord
from rac_core.arc import ArcController, ArcPrior
from rac_core.baselines import PidController
from rac_core.controller import MAX_STEP_TICKS, TELEMETRY, Controller
from rac_core.estimator import StateEstimator
from rac_core.model import theta_from_physical
from rac_core.predictor import CommandTimeline, StatePredictor
from rac_core.rac import RacController, ThetaBounds
from rac_core.trajectory import StartupBlend, make_trajectory

CONTROLLERS = ("rac", "pid", "nominal", "arc")
#: Real time: a sample is taken for another instant than its timestamps say when it fits the
#: estimate there within, and better by, that many standard deviations (one tick at 60 mm/s
#: is ~30 sigma); a loop that rings fits nowhere and keeps its timestamps' instants
ASSOCIATE = 4.0
#: ... at most this many in a row: an estimate a tick off fits every next sample a tick off
#: too, so past it the timestamps' instant is taken (timestamps err one sample at a time)
OVERRULE_MAX = 3
#: ... and only once the estimate has converged: not on the first samples of a run
ASSOCIATE_AFTER = 100

Reference = Callable[[float], tuple[float, float, float, float]]


def build_controller(cfg: BenchConfig, kind: str, gain_set: str) -> Controller:
    """The RAC, the nominal law (the RAC with adaptation off, at the initial estimates) or PID."""
    m = cfg.cylinder
    if kind == "pid":
        return PidController(cfg.pid_gains(gain_set), m)
    if kind == "arc":
        nom = cfg.nominal
        prior = ArcPrior(eta=nom.eta, beta=nom.beta, b=nom.b,
                         **dataclasses.asdict(cfg.datasheet))
        return ArcController(m, cfg.arc[gain_set], prior, cfg.arc_bounds, cfg.loop.dt)
    if kind not in CONTROLLERS:
        raise ValueError(f"controller must be one of {CONTROLLERS}, not {kind!r}")
    gains = cfg.rac_gains(gain_set)
    if kind == "nominal":
        gains = dataclasses.replace(gains, adapt=False)
    nominal = theta_from_physical(cfg.nominal.eta, cfg.nominal.beta, cfg.nominal.b, m)
    bounds = ThetaBounds.around(nominal, cfg.bounds.lower_factor, cfg.bounds.upper_factor)
    theta0 = theta_from_physical(cfg.initial.eta, cfg.initial.beta, cfg.initial.b, m)
    return RacController(
        m, gains, bounds, theta0,
        ps_nominal=cfg.plant.ps_nominal, pt_nominal=cfg.plant.pt_nominal,
    )


def build_reference(cfg: BenchConfig, name: str | None, y0: float) -> Reference:
    """The configured trajectory, blended in from the measured start position."""
    rc = cfg.reference
    name = name or rc.trajectory
    params = dict(rc.params.get(name, {}))
    if name == "waypoints" and "file" in params:  # the file is I/O: read here, not in rac_core
        from bench.waypoints import read_waypoints_csv

        params["times"], params["positions"] = read_waypoints_csv(params.pop("file"))
    try:
        traj = make_trajectory(name, **params)
    except ValueError as exc:
        raise ConfigError(f"reference {name!r}: {exc}") from exc
    if rc.blend_s > 0.0:
        traj = StartupBlend(traj, y0, rc.blend_s)
    return traj


class _Shifted:
    """A reference that starts at t0: ``ref(t - t0)`` (a run armed mid-way through the loop)."""

    __slots__ = ("ref", "t0")

    def __init__(self, ref: Reference, t0: float) -> None:
        self.ref, self.t0 = ref, t0

    def __call__(self, t: float) -> tuple[float, float, float, float]:
        return self.ref(t - self.t0)


_B_H = TELEMETRY.index("b_h")
_new_tuple = tuple.__new__


class ControlStep:
    """Estimator + reference + controller for one run; call once per tick.

    ``__call__`` returns the valve command and leaves the tick's ``TickRecord`` in
    ``record``: reference, estimate (or truth), pressures and the controller's telemetry at
    the sample time; the law itself works on the predicted state (predictor).
    ``t0``: when the run starts (the reference's time origin; the loop's time goes on).

    Time is the tick's t, not a count of calls: after n skipped ticks (an overrun: no call)
    the estimator and the law step over the n + 1 ticks that passed (at most MAX_STEP_TICKS),
    and on a repeated sample (``repeat``) the estimator only predicts.
    """

    def __init__(
        self,
        cfg: BenchConfig,
        controller: str,
        gain_set: str,
        y0: float,
        trajectory: str | None = None,
        realtime: bool = False,
        t0: float = 0.0,
        latency_s: float = 0.0,
    ) -> None:
        self.dt = cfg.loop.dt
        self.model = cfg.cylinder
        self.controller: Controller = build_controller(cfg, controller, gain_set)
        self.controller.reset(y0)
        self.estimator = StateEstimator(cfg.estimator, cfg.cylinder, self.dt)
        self.estimator.reset(y0)
        ref = build_reference(cfg, trajectory, y0)
        self.reference: Reference = _Shifted(ref, t0) if t0 else ref
        # a law that leads its own feed-forward (Controller.PREDICTED false) gets no prediction
        self.predicts = self.controller.PREDICTED
        lag = self.predicts and self.controller.predicts_valve_lag
        self.lag_ticks = cfg.predictor[gain_set].valve_lag_ticks if lag else 0
        # latency_s: where no timestamps say it (offline, lockstep), the command acts this long
        # after its sample (bench.timing.run_latency); the timeline then counts it in flight
        # as on the bus
        self.latency_s = latency_s
        realtime = realtime or latency_s > 0.0
        self.timeline = CommandTimeline(self.dt, cfg.loop.bus_latency_s if realtime else 0.0)
        self.predictor = StatePredictor(cfg.cylinder, self.dt, cfg.predictor[gain_set].substeps)
        self.realtime = realtime
        self.hold_after_late_s = 0.02
        # after skipped ticks, a law that cancels their trace holds for as long as it says
        self._skip_hold_s = self.controller.skip_hold_s
        self._hold_until = -1.0
        # the predictor runs on the data-sheet values: fed the adapting estimates, it and the
        # adaptation chase each other (seen: theta to its lower bounds within seconds)
        self._phys = (cfg.nominal.eta, cfg.nominal.beta, cfg.nominal.b)
        self.record = TickRecord(t0, *(math.nan,) * 11, (math.nan,) * len(TELEMETRY))
        # the reference at the instants the law already used (t + lead): the log's reference
        # at t when a tick's t is one of them, evaluated once (the reference is pure in t)
        self._ahead: deque[tuple[float, tuple[float, float, float, float]]] = deque()
        self._t_call: float | None = None  # t of the previous call
        self._t_sample = -math.inf  # t of the call that brought the newest sample
        # real time (``ahead`` given): instants on the tick grid [s]
        self._t_measured = -math.inf  # of the newest sample, where the estimate placed it
        self._t_est = -math.inf  # the estimate's (past _t_measured: predicted on)
        self._measured: tuple[float, ...] = ()  # the estimator at _t_measured, once predicted
        self._stamp_off = 0.0  # _t_measured minus the instant its timestamps said [s]
        self._overruled = 0  # samples in a row placed elsewhere than their timestamps say
        self._samples = 0  # new samples so far (the estimate converges over the first ones)
        self.samples_moved = 0  # new samples placed elsewhere than their timestamps said
        self._due = math.inf  # the valve instant the last command was for (none yet: inf)

    def __call__(
        self,
        t: float,
        ym: float,
        p: tuple[float, float, float, float],
        x_true: tuple[float, float, float] | None = None,
        t_sample: float | None = None,
        t_now: float | None = None,
        repeat: bool = False,
        ahead: int | None = None,
        sent: int | None = None,
    ) -> float:
        """Command for time t from the measured position ym and pressures p = (p1, p2, ps, pt).

        With x_true (full-state mode, the paper's assumption) the estimator is bypassed.
        On the bus, t_sample is when the sample was taken and t_now when the command goes
        out, on one clock (receive timestamps): they say which commands are still in flight.
        ``repeat``: ym and p are the sample an earlier call used (no new one came in: the
        simulator or the bench stalled); it is not measured again, and not adapted on.
        ``ahead`` (real time, locked to the sensor frames): the loop's guess from timestamps
        of how many ticks after t the new sample was taken (1: a tick that woke late found the
        next one in; -1: an older one came); it is estimated there or at the instant next to
        it that it fits decisively better, and the law works on from there; not where the
        guess is as many ticks past the last sample as the sensor sent samples since (``sent``,
        its alive counter's step): then it is sure. None: the sample is of t.
        """
        dt = self.dt
        step = self._elapsed(t)  # since the previous call: dt, or more after skipped ticks
        if x_true is not None:
            x, age = x_true, 0.0
        else:
            x, age = (self._estimate(t, ym, p, step, repeat) if ahead is None
                      else self._estimate_stamped(t, ym, p, step, repeat, ahead, sent))
        t_x = t if ahead is None else self._t_est  # the estimate's instant
        # Control the state the command will meet: it acts after the commands in flight (and
        # the valve's lag). Offline and in lockstep it acts at once, at the sample instant.
        if t_sample is None or t_now is None:
            t_sample, t_now = t, t + self.latency_s - self.timeline.latency_s
        elif not math.isfinite(t_sample):  # no receive timestamp: assume half a tick old
            t_sample = t_now - 0.5 * dt
        else:  # the estimate is for t_sample + age (a repeated sample's: predicted over it)
            t_sample += age
        commands = self.timeline.horizon(t_sample, t_now, self.lag_ticks)
        # the last command reached the valve after the instant it was for (the one after its
        # sample): the valve took the one before it there, and the new one (if on time)
        # replaces it unapplied (the timeline's next-cycle rule; an on-arrival valve applied
        # part of it). Instants on the sample clock, as the timeline's.
        if step <= dt:
            late_last = self.timeline.last(self._due)
            if late_last is not None:
                self.controller.missed_command = late_last[0] - late_last[1]
        # no adapting (eq. 17) on an old sample, after skipped ticks, nor on a late tick:
        # a command that never went out, or may never act (nor for a settling time after:
        # it shows in sigma for ~3/K, and adapting on that drives theta1_hat to its bound;
        # seen at 5% late ticks, and at 5% skipped ones), nor on a sample of another instant
        # than its timestamps said (moved: the bus's timing was off there too)
        late = len(commands) > self.lag_ticks + (1 if self.realtime else 0)
        other = late or repeat or ahead or (ahead is not None and self._stamp_off)
        if other or step > dt:
            hold = self.hold_after_late_s
            if not other and self._skip_hold_s is not None:
                hold = self._skip_hold_s  # skipped ticks alone, a law that cancels them says
            self._hold_until = max(self._hold_until, t + hold)
        self.controller.hold_adaptation = t < self._hold_until
        if self.predicts:
            x_pred, p_pred = self.predictor.predict(x, p, commands, *self._phys)
            lead = len(commands) * dt
        else:
            x_pred, p_pred, lead = x, p, 0.0
        ref_at = self.reference(t_x + lead)
        # eqs. (11) int(e_y) and (17) theta_hat integrate over time: Euler over the real step
        u = self.controller.update(ref_at, x_pred, p_pred, step)
        self.timeline.sent(t_now, u)
        self._due = t_sample + dt
        telemetry = self.controller.telemetry()
        b_h = telemetry[_B_H]
        if math.isfinite(b_h):  # the estimator's damping follows the controller's estimate
            self.estimator.set_damping(b_h)
        # the log pairs the reference and the state at the sample time t (not the predicted
        # instant the law worked on), so y - y_d is the tracking error at t (at the sample's
        # instant, ``ahead`` ticks later, when the tick found a newer sample)
        if lead:
            ref = self._reference_at(t_x)
            self._ahead.append((t_x + lead, ref_at))
        else:
            ref = ref_at
        # tuple.__new__, as namedtuple's own _make does, without its Python-level __new__
        self.record = _new_tuple(TickRecord, (t, ref[0], x[0], ref[1], x[1], ref[2], x[2], u,
                                              p[0], p[1], p[2], p[3], telemetry))  # type: ignore
        return u

    def _reference_at(self, t: float) -> tuple[float, float, float, float]:
        """The reference at t: kept from an earlier tick that evaluated it at exactly t."""
        ahead = self._ahead
        while ahead and ahead[0][0] < t:
            ahead.popleft()
        if ahead and ahead[0][0] == t:
            return ahead[0][1]
        return self.reference(t)

    def _elapsed(self, t: float) -> float:
        """Time since the previous call [s]: whole ticks, at least one, at most MAX_STEP_TICKS."""
        t_last, self._t_call = self._t_call, t
        dt = self.dt
        if t_last is None or t - t_last < 1.5 * dt:
            return dt
        return dt * min(round((t - t_last) / dt), MAX_STEP_TICKS)

    def _estimate(self, t: float, ym: float, p: tuple[float, float, float, float], step: float,
                  repeat: bool) -> tuple[tuple[float, float, float], float]:
        """The estimate at t and the age of the sample in it [s]: a Kalman step over ``step``
        with ym, or (a repeated sample) the time update alone."""
        if repeat and self._t_sample > -math.inf:
            return self.estimator.predict(step), t - self._t_sample
        self._t_sample = t
        return self.estimator.update(ym, p[0], p[1], step), 0.0

    def _estimate_stamped(self, t: float, ym: float, p: tuple[float, float, float, float],
                          step: float, repeat: bool, ahead: int, sent: int | None
                          ) -> tuple[tuple[float, float, float], float]:
        """Real time: ``_estimate`` with each sample at the instant it was taken, the
        timestamps' guess ``ahead`` ticks past t or the one it fits (``_associate``); the
        estimate is for ``_t_est`` (at least t). Returns it and how far its instant is past
        the one the sample's timestamps say [s]."""
        est, dt = self.estimator, self.dt
        if repeat and self._t_measured > -math.inf:
            if self._t_est < t:  # predicted on to t (from the sample's instant, kept)
                if self._t_est == self._t_measured:
                    self._measured = est.snapshot()
                x = est.predict(t - self._t_est)
                self._t_est = t
            else:  # the sample is of t or later already
                x = est.predict(0.0)
            return x, self._t_est - self._t_measured + self._stamp_off
        guess = t + ahead * dt if ahead else t
        at, last = guess, self._t_measured
        if last > -math.inf:
            self._samples += 1
            if sent is not None and round((guess - last) / dt) == sent:
                self._overruled = 0  # as many ticks on as samples sent: the counter agrees
            else:
                at = self._associate(ym, guess)
            if at < self._t_est:  # before the instant predicted to: from the sample's again
                est.restore(self._measured)
                self._t_est = last
            n = round((at - self._t_est) / dt)
            h = dt if n == 1 else n * dt  # whole ticks (0: the instant predicted to)
        else:
            h = step
        self._t_measured = self._t_est = at
        self._stamp_off = at - guess
        if at != guess:
            self.samples_moved += 1
        return est.update(ym, p[0], p[1], h), self._stamp_off

    def _fit(self, ym: float, at: float) -> float:
        """``StateEstimator.misfit`` of a sample at instant ``at``: from the estimate, or
        before the instant it was predicted to, from the last sample's (then restored)."""
        est = self.estimator
        if at >= self._t_est:
            return est.misfit(ym, at - self._t_est)
        now = est.snapshot()
        est.restore(self._measured)
        f = est.misfit(ym, at - self._t_measured)
        est.restore(now)
        return f

    def _associate(self, ym: float, guess: float) -> float:
        """The instant [s] of a new sample: the timestamps' ``guess``, or one of the ticks
        from two before to one after it where the sample fits (within
        ASSOCIATE sigma) and decisively better (by as much), after the previous
        sample's; at most OVERRULE_MAX in a row, then the guess (an estimate placed a tick off
        fits every next sample a tick off too; it is put back, at the previous sample's
        instant at the earliest). A late tick and a late sample look alike by their
        timestamps, not by where the piston was."""
        dt, last = self.dt, self._t_measured
        after = last + 0.5 * dt  # the first instant a new sample can be of
        fit = self._fit(ym, guess) if guess > after else math.inf
        if fit < ASSOCIATE or self._samples <= ASSOCIATE_AFTER:
            self._overruled = 0
            return guess
        best, best_fit = guess, fit
        for ticks in (-2, -1, 1):
            at = guess + ticks * dt
            if at > after:
                f = self._fit(ym, at)
                if f < ASSOCIATE and f + ASSOCIATE < best_fit:  # fits there, and far better
                    best, best_fit = at, f
        if best == guess or self._overruled >= OVERRULE_MAX:
            self._overruled = 0  # the guess; at the previous sample's instant at the earliest
            return guess if guess > last else last
        self._overruled += 1
        return best
