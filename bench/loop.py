"""The controller node: a fixed-step 1 kHz loop over CAN (or lockstep with the simulator).

Each tick (``ControllerNode._tick``): the newest valid feedback (``bench.intake``) goes to the
supervisor (:class:`bench.supervisor.Supervisor`), the estimator and the control law
(:class:`ControlStep`) run while it says RUNNING, VALVE_CMD goes out (the safe command, enable
off, in every other state), then the slower frames due (``bench.slow_frames``), and the
tick's record to the log. Valid OPERATOR_CMD frames go to the supervisor (arm, stop, reset);
each entry into RUNNING starts a new control step, its reference from the measured position.
With SecOC on (``[secoc]``), every VALVE_CMD carries a MAC, and a SECOC_SYNC goes out before
the first command and then before every ``SECOC_SYNC`` cycle's worth of commands; with
``[secoc] feedback`` the feedback is used only when it verifies with this session
(``bench.intake``, ``dbc.feedback_auth``), and the first sync goes out while waiting for it.
The drivers are ``bench.realtime`` and ``bench.lockstep``. The per-tick log is appended to a
preallocated buffer and written by a background thread (:class:`LogWriter`). python-can
errors on send or receive are faults, never crashes; whatever ends the run, the safe command
and a final CTRL_STATUS go out and the log is closed complete (docs/safety.md).
"""

from __future__ import annotations

import math
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import can

from bench.config import BenchConfig
from bench.console import status_line
from bench.control_step import ControlStep
from bench.dither import Dither
from bench.errors import BenchError, BusError
from bench.feedback import Feedback
from bench.intake import WATCHED, Intake
from bench.live_params import LiveParams, default_values, gains_for
from bench.lockstep import run_lockstep
from bench.logfile import CONTROLLER_COLUMNS, TICK_COLUMNS
from bench.logwriter import LogWriter
from bench.realtime import run_realtime
from bench.secoc_session import REFUSED_AFTER, SecocSession
from bench.slow_frames import SlowFrames, busy_ticks
from bench.supervisor import Supervisor
from bench.tick_record import TickRecord
from bench.tick_timing import TickTiming
from canbus.modes import MODES
from canbus.receive import BUS_ERRORS, recv_foreign
from canbus.spin import lockstep_spin
from dbc import secoc
from dbc.codec import Codec
from dbc.enums import ControllerState, FaultCode
from dbc.feedback_auth import FeedbackVerifier
from dbc.param_auth import ParamVerifier, encode_ack
from dbc.receiver import Decoded
from rac_core.controller import TELEMETRY

TIMING_COLUMNS = ("tick_late_s", "compute_s", "fb_age_s", "state", "fault")
BUS_LOG_COLUMNS = (*TICK_COLUMNS, *CONTROLLER_COLUMNS, *TIMING_COLUMNS)
FIRST_SYNC_WAIT_S = 0.25  # authenticated feedback: the first sync without a VALVE_FV after this
WAIT_SYNC_REPEAT_S = 1.0  # ... and again after this while no feedback verifies [s]
_NAN_TELEMETRY = (math.nan,) * len(TELEMETRY)


@dataclass(frozen=True, slots=True)
class LoopOptions:
    """How `rac run` runs: mode, duration, controller, trajectory, limits."""

    mode: str = "realtime"
    duration_s: float = 10.0
    controller: str = "rac"
    gain_set: str = "bench"  # bench.config.GAIN_SETS; "bench" for real time over the bus
    trajectory: str | None = None
    start_timeout_s: float = 5.0  # wait this long for the first feedback
    lockstep_timeout_s: float = 2.0  # lockstep: the simulator must answer within this
    status_period_s: float = 0.2  # console status line
    spin_s: float = 200e-6  # final busy-wait before a deadline; 0 when sharing a process
    # Phase lock: nudge the tick grid so ticks fall sync_offset_s after the sensor's frames
    # (their receive timestamps), so a command always reaches the valve before its next
    # sample instant: a fixed one-tick transport delay, which the predictor expects.
    sync_to_feedback: bool = True
    sync_offset_s: float = 300e-6
    sync_gain: float = 0.05  # fraction of the phase error corrected per tick
    sync_max_step_s: float = 20e-6
    sync_wait_margin_s: float = 300e-6  # a late sample is awaited until this before the next tick
    lock_in_s: float = 0.3  # READY: phase-lock this long before the first control tick
    latency_s: float = 0.0  # lockstep: the simulator's command latency (bench.timing.run_latency)
    # identification (`rac run --dither`, bench.excite): sines (amplitude [V], frequency [Hz],
    # phase [rad]) added to the controller's command from the run's start, within +-u_max
    dither: tuple[tuple[float, float, float], ...] = ()

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, not {self.mode!r}")
        if not self.duration_s > 0.0:
            raise ValueError("duration_s must be > 0")


@dataclass
class LoopResult:
    """What a run did: ticks, counters, where the log went."""

    ticks: int = 0
    overruns: int = 0
    stale_ticks: int = 0  # ticks without a new valid POS_FB and PRES_FB
    samples_moved: int = 0  # real time: samples taken at another instant than their stamps'
    tx_errors: int = 0  # python-can exceptions on send
    rx_ok: int = 0
    rx_bad: dict[str, int] = field(default_factory=dict)
    wall_s: float = 0.0
    log_path: Path | None = None
    reason: str = "completed"


class ControllerNode:
    """The bench-side loop; talks only to ``can.BusABC`` and the codec.

    ``clock`` (monotonic), ``sleep`` and ``wall`` (the base of frames' receive timestamps)
    are injectable: a test passes one ``canbus.clock.VirtualClock`` for all three.
    """

    def __init__(
        self,
        bus: can.BusABC,
        cfg: BenchConfig,
        opts: LoopOptions,
        log_dir: str | Path,
        *,
        codec: Codec | None = None,
        clock: Callable[[], float] = time.perf_counter,
        sleep: Callable[[float], None] = time.sleep,
        wall: Callable[[], float] = time.time,
        status: Callable[[str], None] | None = None,
        trace: Callable[[can.Message], None] | None = None,
        peer: Callable[[float], None] | None = None,
        event: Callable[[str], None] | None = None,
    ) -> None:
        self.bus = bus
        self.cfg = cfg
        self.opts = opts
        self.codec = codec or Codec.load(secoc_key=cfg.secoc.key_bytes)
        self.own_ids = self.codec.ids_sent_by("CONTROLLER")
        self.clock = clock
        self.sleep = sleep
        self.wall = wall
        self.status = status
        self.trace = trace
        self.peer = peer  # rac demo: the simulator node's tick, run on this loop's clock
        self.dt = cfg.loop.dt
        self.n_ticks = round(opts.duration_s / self.dt)
        self.writer = LogWriter(log_dir, BUS_LOG_COLUMNS, self.n_ticks + 1)
        self.result = LoopResult()
        # lockstep: the simulator answers within its tick's work; spin for it while that
        # pays, when pinned to a CPU
        self.lockstep_spin = lockstep_spin(cfg.loop.lockstep_spin_s)
        self.sup = Supervisor(cfg.supervisor, cfg.loop.safe_command)
        # newest valid feedback; PRES_TANK_FB is slow: until it comes, the nominal tank pressure
        self.fb = Feedback(pt=cfg.plant.pt_nominal)
        watched = {self.codec.frame(n).frame_id: n for n in WATCHED}  # another controller's?
        self.intake = Intake(bus, self.own_ids, self.codec.receiver(), self.sup, self.fb, trace,
                             watched=watched, secured=self.codec.secured)
        self._own_frames = self.intake.own  # what _send puts on the watched IDs
        self.session = SecocSession(self.codec, self.sup) if self.codec.secured else None
        self.intake.session = self.session
        key = self.codec.secoc_key
        if key is not None and cfg.secoc.feedback:  # feedback used only when its tag verifies
            self.intake.auth = FeedbackVerifier(key, self.codec)
        self.result.rx_bad = self.intake.rx_bad  # one dict: counted as frames come in
        self.slow = SlowFrames(self.codec, self.dt)
        self.timing = TickTiming(self.codec, self.dt)  # CTRL_TIMING_*: the loop's timing
        # the ticks of the slow frames' common cycle on which one of them is due
        self._slow_busy = busy_ticks((*self.slow.phases(), *self.timing.phases()))
        # parameters changed while running ([live], PARAM_SET authenticated: docs/panel.md)
        self.live = LiveParams(cfg.live, default_values(
            cfg.live, gains_for(cfg, opts.controller, opts.gain_set)))
        self.params_auth = ParamVerifier(cfg.secoc.key_bytes, self.codec)
        self.intake.on_param = self._param_frame
        self.event = event  # one line per supervisor transition or warning
        self._n_trans = self._n_warn = 0  # transitions and warnings handed to event
        self.closing = False  # set once the run's final sequence has started
        self.k = 0  # index of the current (last) tick
        self.fb_age = math.nan  # age of the newest POS_FB at the tick [s] (logged)
        # real time, locked: the sample periods the newest POS_FB seems past the tick's own
        self.sample_ahead: int | None = None
        self.used_counter = -1  # POS_FB counter of the sample the last control step used
        self.next_status = 0.0  # when the console status line is due next (our clock)
        self._t_pres_used = -math.inf  # arrival of the PRES_FB the last control step used
        self.u = cfg.loop.safe_command
        self.step: ControlStep | None = None
        self._run_no = 0  # the supervisor's run count the current control step belongs to
        self._sync_every = max(1, round(self.codec.frame("SECOC_SYNC").cycle_time / self.dt))
        self._sync_left = 0  # commands until the next SECOC_SYNC (0: before the next one)
        self._next_wait_sync = 0.0  # waiting for feedback: when to sync again [s of waiting]
        self._dither = Dither(opts.dither)
        self._dithering = bool(self._dither)  # tested per tick: no __bool__ call
        self._dither_t0 = 0.0  # the current control run's start (the dither's time origin)
        self._u_max = cfg.plant.valve.u_max

    @property
    def state(self) -> ControllerState:
        return self.sup.state

    @property
    def fault(self) -> FaultCode:
        return self.sup.fault

    # -- frames ------------------------------------------------------------------------------

    def _drain(self) -> None:
        """Every queued frame into the feedback, without blocking."""
        self.intake.drain(self.clock())

    def _send(self, msg: can.Message) -> None:
        if msg.arbitration_id in self.intake.watched:  # its echo is ours, not another's
            self._own_frames.sent(msg)
        try:
            self.bus.send(msg)
        except BUS_ERRORS as exc:
            self.result.tx_errors += 1
            self.sup.bus_error("send", exc)
            return
        if self.trace is not None:
            msg.timestamp = self.wall()
            self.trace(msg)

    def send_command(self, u: float) -> None:
        """VALVE_CMD with ``u``, enabled only in RUNNING."""
        self.send_valve(u, self.state == ControllerState.RUNNING)

    def send_valve(self, u: float, enable: bool) -> None:
        """VALVE_CMD, preceded by SECOC_SYNC when one is due (SecOC on)."""
        codec = self.codec
        session = self.session
        if session is not None:
            if self._sync_left <= 0 or session.resync:
                self._sync()
            self._sync_left -= 1
        self._send(codec.encode_valve_command(u, enable=enable, fb_counter=self.fb.pos_counter))

    def _sync(self) -> None:
        """SECOC_SYNC: where this session's freshness stands; also the feedback's challenge."""
        assert self.session is not None
        codec = self.codec
        self._sync_left = self._sync_every
        self.session.synced(codec.freshness)
        if self.intake.auth is not None:
            self.intake.auth.challenge(codec.freshness >> secoc.COUNTER_BITS)
        self._send(codec.encode_secoc_sync())

    def _param_frame(self, r: Decoded, data: bytes | bytearray) -> None:
        """A PARAM_SYNC or PARAM_SET (CRC passed): authenticated, then decided next tick."""
        verdict = self.params_auth.check(r, data)
        if verdict is not None:
            self.live.request(verdict)

    def _live_tick(self, k: int, t: float) -> None:
        """Decide parameter requests (PARAM_ACK each, one event line, params.csv on disk at
        once: rare, operator-paced ticks) and advance ramps."""
        decided = self.live.tick(k, t, self.sup.state, self.step)
        for i, result, value in decided:
            try:
                self._send(encode_ack(self.codec, i, result, value))
            except ValueError as exc:  # a value the frame cannot carry: the log still has it
                if self.event is not None:
                    self.event(f"PARAM_ACK not sent: {exc}")
            if self.event is not None:
                d = self.live.log[-1]
                self.event(f"tick {k} t {t:.3f} s: param {d.name} = {d.requested:g}: {d.result}")
        if decided:
            try:
                self.live.write(self.writer.dir)
            except OSError as exc:  # the run goes on; the end of the run tries again
                if self.event is not None:
                    self.event(f"params.csv not written: {exc}")

    def _send_status(self) -> None:
        self._send(self.slow.status(self.sup, self.result.overruns,
                                    sum(self.result.rx_bad.values())))

    def events(self) -> bool:
        """Hand new transitions and warnings to ``event``; True if the state changed."""
        sup = self.sup
        nt, nw = len(sup.transitions), len(sup.warnings)
        if nt == self._n_trans and nw == self._n_warn:
            return False
        if self.event is not None:
            for tr in (*sup.transitions[self._n_trans:], *sup.warnings[self._n_warn:]):
                self.event(str(tr))
        changed = nt != self._n_trans
        self._n_trans, self._n_warn = nt, nw
        return changed

    def _send_slow(self, k: int, rec: TickRecord) -> None:
        """CTRL_STATUS and telemetry on their decimations (CTRL_STATUS also on a change),
        CTRL_TRANSITION for each transition, the timing frame due."""
        first = self._n_trans
        changed = self.events()  # a transition: its CTRL_TRANSITION and CTRL_STATUS
        busy = self._slow_busy
        if not (changed or busy[k % len(busy)] or self.timing.pending):
            return  # most ticks: no slow frame is due
        if changed or self.slow.status_due(k):
            self._send_status()
        for msg in self.slow.transitions(k, self.sup.transitions, first):
            self._send(msg)
        timing = self.timing.frame(k)
        if timing is not None:
            self._send(timing)
        if self.step is None:
            return
        # the controller's latest telemetry (its last step's, outside RUNNING too)
        for msg in self.slow.telemetry(k, rec.y - rec.y_d, self.step.record.telemetry):
            self._send(msg)

    # -- one tick ----------------------------------------------------------------------------

    def _tick(self, k: int, late: float, send: bool = True) -> None:
        """Control tick ``k``; ``send=False`` leaves its command to the caller (lockstep)."""
        t0 = self.clock()
        t = k * self.dt
        self.k = k
        self.intake.tick = k
        sup = self.sup
        fb = self.fb
        if self.writer.error is not None and sup.state is not ControllerState.FAULT:
            # the record is being lost: stop safe (again after a RESET), say why
            sup.trip(k, t, FaultCode.LOG_WRITE, f"log write failed: {self.writer.error}")
        if not (fb.new_pos and fb.new_pres):
            self.result.stale_ticks += 1
        control = sup.tick(k, t, fb, self.result.overruns)
        fb.new_pos = fb.new_pres = False
        if control and self._run_no != sup.runs:  # a new run: fresh estimates, reference
            self._run_no = sup.runs
            if self.step is not None:
                self.result.samples_moved += self.step.samples_moved
            self.step = ControlStep(
                self.cfg, self.opts.controller, self.opts.gain_set, fb.y, self.opts.trajectory,
                realtime=self.opts.mode == "realtime", t0=t,
                latency_s=self.opts.latency_s if self.opts.mode == "lockstep" else 0.0,
            )
            sup.estimate_bounds = tuple((n, TELEMETRY.index(n), lo, hi)
                                        for n, (lo, hi) in self.step.controller.bounds().items())
            self.live.attach(self.step, t)
            self._dither_t0 = t
        if self.live.busy:
            self._live_tick(k, t)
        if control and self.step is not None:
            # an old sample (position or pressures) is not measured again, nor adapted on
            used = self.used_counter
            repeat = fb.pos_counter == used or fb.t_pres < self._t_pres_used
            self.used_counter = fb.pos_counter
            self._t_pres_used = fb.t_pres
            p = fb.pressures
            if self.opts.mode == "realtime":  # which commands are in flight: timestamps
                lat = self.cfg.loop.bus_latency_s
                # POS_FBs the sensor sent since the last sample used (its alive counter's step)
                sent = (fb.pos_counter - used) % 16 if used >= 0 else None
                u = self.step(t, fb.y, p, t_sample=fb.pos_stamp - lat, t_now=self.wall(),
                              repeat=repeat, ahead=self.sample_ahead, sent=sent)
            else:
                u = self.step(t, fb.y, p, repeat=repeat)
            rec = self.step.record
            if self._dithering:  # the command sent (and logged) is the controller's plus it
                um = self._u_max
                u = min(um, max(-um, u + self._dither(t - self._dither_t0)))
                rec = rec._replace(u=u)
            tel = rec.telemetry
            u_ok = sup.command(k, t, u, rec.y - rec.y_d, tel)
            if u_ok != u:  # tripped on this tick's output: log what was sent
                u = u_ok
                rec = rec._replace(u=u)
        else:
            u = sup.safe_command
            nan = math.nan
            yd, vd, ad = self.step.reference(t)[:3] if self.step is not None else (nan,) * 3
            rec = TickRecord(t, yd, fb.y, vd, nan, ad, nan, u, fb.p1, fb.p2, fb.ps, fb.pt,
                             _NAN_TELEMETRY)
        self.u = u
        if send:
            self.send_command(u)
        if sup.state is ControllerState.STOPPING and not self.closing:  # an operator STOP
            sup.stopped(k, t)
        self._send_slow(k, rec)
        compute = self.clock() - t0
        self.writer.append((*rec[:-1], *rec.telemetry, late, compute, self.fb_age,
                            float(sup.state), float(sup.fault)))
        self.timing.sample(late, compute, self.fb_age)
        self.result.ticks += 1

    # -- start and end -----------------------------------------------------------------------

    def wait_first_feedback(self) -> None:
        """Until a valid POS_FB and PRES_FB are in, at most start_timeout_s (BenchError)."""
        start = self.clock()
        deadline = start + self.opts.start_timeout_s
        intake = self.intake
        while self.clock() < deadline:
            if self.peer is not None:
                self.peer(self.clock())
            if intake.auth is not None:
                self._sync_for_feedback(self.clock() - start)
            try:
                msg = recv_foreign(self.bus, intake.own_ids, 0.01)  # another controller: seen
            except BUS_ERRORS as exc:  # nothing has moved yet: a clear error
                raise BusError(f"CAN receive failed before the start: {exc}") from exc
            if msg is not None:
                intake.frame(msg, self.clock())
            if intake.has_both():
                return
            session = self.session
            if intake.auth is not None and session is not None and (
                    session.unverified_fv >= REFUSED_AFTER):
                return  # another key: no feedback will verify; FAULT SESSION_REFUSED at tick 0
        bad = intake.auth_startup
        if bad:
            raise BenchError(
                f"no authenticated POS_FB and PRES_FB within {self.opts.start_timeout_s:g} s: "
                f"feedback came but did not verify with this controller's SecOC session "
                f"({', '.join(f'{k} {n}' for k, n in sorted(bad.items()))}): a replay, a "
                "sensor with another key, or one that does not sign ([secoc] feedback)")
        raise BenchError(
            f"no valid POS_FB and PRES_FB within {self.opts.start_timeout_s:g} s: "
            "is the simulator (or the bench) on this bus?"
        )

    def _sync_for_feedback(self, waited_s: float) -> None:
        """Waiting for authenticated feedback: the sensor signs over this session, so its
        SECOC_SYNC goes out first, once the valve's VALVE_FV has been seen (the session then
        starts above it: ``bench.secoc_session``) or after ``FIRST_SYNC_WAIT_S`` without one;
        again when the session moved, and every ``WAIT_SYNC_REPEAT_S`` while nothing verifies
        (a lost sync; more often would re-adopt the session at a valve that took none of its
        commands yet)."""
        session = self.session
        assert session is not None
        if session.base is None:
            if session.valve_fv_high is None and waited_s < FIRST_SYNC_WAIT_S:
                return
        elif not session.resync and waited_s < self._next_wait_sync:
            return
        self._next_wait_sync = waited_s + WAIT_SYNC_REPEAT_S
        self._sync()

    def run(self) -> LoopResult:
        """Run for the configured duration; the log is complete whatever ends the run.

        KeyboardInterrupt (SIGINT, and SIGTERM in `rac run`) is re-raised after the safe
        stop; any other exception but a BenchError before the start is a FAULT (INTERNAL):
        the run ends safely and returns, with the traceback in ``result.reason``.
        """
        start = self.clock()
        sup = self.sup
        try:
            if self.opts.mode == "lockstep":
                run_lockstep(self)
            else:
                run_realtime(self)
            if self.result.reason == "completed":
                sup.stop(self.k, self.k * self.dt, FaultCode.NONE, "run completed")
        except KeyboardInterrupt:
            self.closing = True
            self.result.reason = "interrupted"
            sup.stop(self.k, self.k * self.dt, FaultCode.OPERATOR_STOP, self.stop_message)
            raise
        except BenchError:
            self.closing = True
            self.result.reason = "error"
            raise
        except Exception as exc:  # a bug must not leave the valve driven
            self.closing = True
            self.result.reason = "internal error: " + traceback.format_exc()
            sup.trip(self.k, self.k * self.dt, FaultCode.INTERNAL,
                     f"internal error: {type(exc).__name__}: {exc}")
        finally:
            self.closing = True
            self._send_final()
            self.result.ticks = len(self.writer.log)  # rows == ticks, whatever interrupted
            if self.step is not None:
                self.result.samples_moved += self.step.samples_moved
            self.result.rx_ok = self.intake.rx_ok
            self.result.wall_s = self.clock() - start
            self.result.log_path = self.writer.close()
            try:
                self.live.write(self.writer.dir)
            except OSError as exc:
                if self.event is not None:
                    self.event(f"params.csv not written: {exc}")
        return self.result

    stop_message = "interrupted (SIGINT)"  # `rac run` sets the signal's name
    final_send_tries = 5

    def _send_final(self) -> None:
        """The safe command (enable off) and a last CTRL_STATUS, whatever ended the run."""
        sup = self.sup
        t = self.k * self.dt
        if sup.state not in (ControllerState.FAULT, ControllerState.SAFE,
                             ControllerState.STOPPING):
            sup.stop(self.k, t, FaultCode.NONE, "run ended")
        self.u = sup.safe_command
        sent = False
        for _ in range(self.final_send_tries):  # a full TX queue may drain: try a few times
            errors = self.result.tx_errors
            try:
                self.send_valve(sup.safe_command, False)
            except Exception as exc:
                self.result.tx_errors += 1
                self.sup.bus_error("send", exc)
            if self.result.tx_errors == errors:
                sent = True
                break
            self.sleep(self.dt)
        if not sent:  # the valve did not get the safe command: that is a FAULT, and loud
            sup.trip(self.k, t, FaultCode.INTERNAL, "final safe command not sent")
        else:
            sup.stopped(self.k, t)
        first = self._n_trans
        self.events()
        try:
            self._send_status()
            for msg in self.slow.transitions(None, self.sup.transitions, first):
                self._send(msg)
        except Exception as exc:
            if self.event is not None:
                self.event(f"final status not sent: {exc!r}")

    def maybe_status(self) -> None:
        """The console status line, every status_period_s."""
        if self.status is not None and self.clock() >= self.next_status:
            self.next_status += self.opts.status_period_s
            self.status(self.status_line())

    def status_line(self) -> str:
        r = self.result
        return status_line(r.ticks * self.dt, self.sup, self.fb, self.u, r.overruns,
                           sum(r.rx_bad.values()))

    def transitions(self) -> list[str]:
        """Every supervisor transition and warning of the run, in order, as text."""
        return [str(tr) for tr in sorted((*self.sup.transitions, *self.sup.warnings))]
