"""The controller node: a fixed-step 1 kHz loop over CAN (or lockstep with the simulator).

Each tick: drain the newest valid feedback frames without blocking, let the supervisor
(:class:`bench.supervisor.Supervisor`) check them, run the estimator and the control law
(:class:`ControlStep`) while it says RUNNING, send VALVE_CMD (the safe command, enable off, in
every other state); CTRL_STATUS goes out at its DBC cycle time and on every state change, the
telemetry frames at theirs. Valid OPERATOR_CMD frames go to the supervisor (arm, stop, reset);
each entry into RUNNING starts a new control step, its reference from the measured position.
With SecOC on (``[secoc]``), every VALVE_CMD carries a MAC, and a SECOC_SYNC goes out before
the first command and then before every ``SECOC_SYNC`` cycle's worth of commands.
The per-tick log is appended to a preallocated buffer and written by a background thread
(:class:`LogWriter`). python-can errors on send or receive are faults, never crashes; whatever
ends the run, the safe command and a final CTRL_STATUS go out and the log is closed complete
(docs/safety.md).
"""

from __future__ import annotations

import math
import sys
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import can

from bench.config import BenchConfig
from bench.control_step import ControlStep
from bench.errors import BenchError, BusError
from bench.feedback import Feedback
from bench.logfile import CONTROLLER_COLUMNS, TICK_COLUMNS
from bench.logwriter import LogWriter
from bench.supervisor import Supervisor
from bench.tick_record import TickRecord
from canbus.rate import FixedRate
from canbus.receive import BUS_ERRORS, drain, recv_foreign
from canbus.spin import AdaptiveSpin, lockstep_spin
from dbc.codec import Codec, Decoded
from dbc.enums import ControllerState, FaultCode, Status
from rac_core.controller import TELEMETRY

TIMING_COLUMNS = ("tick_late_s", "compute_s", "fb_age_s", "state", "fault")
#: An operator tool starts a new alive-counter stream per session (rac ctl): its first frame
#: may repeat or jump the counter. Such a frame is not used, and not an E2E error.
OPERATOR_RESYNC = frozenset({Status.COUNTER_REPEAT, Status.COUNTER_JUMP})
BUS_LOG_COLUMNS = (*TICK_COLUMNS, *CONTROLLER_COLUMNS, *TIMING_COLUMNS)
MODES = ("realtime", "lockstep")
_THETAS = ("th1", "th2", "th3")
_SIGMA, _TH1, _ETA_H, _BETA_H, _B_H = (TELEMETRY.index(n) for n in
                                       ("sigma", "th1", "eta_h", "beta_h", "b_h"))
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
    tx_errors: int = 0  # python-can exceptions on send
    rx_ok: int = 0
    rx_bad: dict[str, int] = field(default_factory=dict)
    wall_s: float = 0.0
    log_path: Path | None = None
    reason: str = "completed"


class ControllerNode:
    """The bench-side loop; talks only to ``can.BusABC`` and the codec."""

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
        self.rx = self.codec.receiver()
        self.own_ids = self.codec.ids_sent_by("CONTROLLER")
        self.clock = clock
        self.sleep = sleep
        self.wall = wall  # the base of frames' receive timestamps (canbus.clock)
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
        self.event = event  # one line per supervisor transition or warning
        self._n_trans = self._n_warn = 0  # transitions and warnings handed to event
        self.closing = False  # set once the run's final sequence has started
        self._k = 0  # index of the current (last) tick
        # newest valid feedback; PRES_TANK_FB is slow: until it comes, the nominal tank pressure
        self.fb = Feedback(pt=cfg.plant.tank_pressure)
        self.fb_age = math.nan  # age of the newest POS_FB at the tick [s] (logged)
        self.sim_time: float | None = None
        self._pos_fresh = False
        self._used_counter = -1  # POS_FB counter of the sample the last control step used
        self._next_status = 0.0  # when the console status line is due next (our clock)
        self._t_pres_used = -math.inf  # arrival of the PRES_FB the last control step used
        self.u = cfg.loop.safe_command
        self.step: ControlStep | None = None
        self._run_no = 0  # the supervisor's run count the current control step belongs to
        self._sync_every = max(1, round(self.codec.frame("SECOC_SYNC").cycle_time / self.dt))
        self._sync_left = 0  # commands until the next SECOC_SYNC (0: before the next one)
        self._periods = {
            name: max(1, round(self.codec.frame(name).cycle_time / self.dt))
            for name in ("CTRL_STATUS", "CTRL_TELEM_TRACK", "CTRL_TELEM_THETA", "CTRL_TELEM_PHYS")
        }

    @property
    def state(self) -> ControllerState:
        return self.sup.state

    @property
    def fault(self) -> FaultCode:
        return self.sup.fault

    # -- frames ------------------------------------------------------------------------------

    def _take(self, r: Decoded, now: float) -> None:
        """Keep a decoded frame's values if valid; count it either way; tell the supervisor
        of bad frames (and of feedback whose sensor status is not OK: not used)."""
        if not r.ok:
            key = r.status.name
            self.result.rx_bad[key] = self.result.rx_bad.get(key, 0) + 1
            if not (r.name == "OPERATOR_CMD" and r.status in OPERATOR_RESYNC):
                self.sup.frame_error(r.status, r.name, self._k)
            return
        self.result.rx_ok += 1
        s = r.signals
        name = r.name
        if name == "POS_FB":
            if s["status"]:
                self.sup.sensor_status(name, s["status"])
                return
            fb = self.fb
            fb.y = s["position"]
            fb.pos_counter = r.counter
            fb.t_pos = now
            fb.new_pos = self._pos_fresh = True
        elif name == "PRES_FB":
            if s["status"]:
                self.sup.sensor_status(name, s["status"])
                return
            fb = self.fb
            fb.p1, fb.p2, fb.ps = s["p1"], s["p2"], s["ps"]
            fb.t_pres = now
            fb.new_pres = True
        elif name == "PRES_TANK_FB":
            self.fb.pt = s["pt"]
        elif name == "OPERATOR_CMD":
            self.sup.operator(s["request"])
        elif name == "SIM_STATUS":
            self.sim_time = s["sim_time"]

    def _recv(self, timeout: float, spin: AdaptiveSpin | None = None) -> can.Message | None:
        """recv_foreign (busy-polling first with ``spin``: lockstep only; a real-time wait is
        timed by the fixed-rate clock); a python-can error is the supervisor's (FAULT), never
        a crash."""
        try:
            return recv_foreign(self.bus, self.own_ids, timeout, spin)
        except BUS_ERRORS as exc:
            self.sup.bus_error("receive", exc)
            return None

    def _on_frame(self, msg: can.Message, now: float) -> Decoded:
        """Every received frame goes through here: trace, decode, keep, stamp."""
        if self.trace is not None:
            self.trace(msg)
        self._pos_fresh = False
        r = self.rx.decode(msg)
        self._take(r, now)
        if self._pos_fresh:
            self.fb.pos_stamp = msg.timestamp
        return r

    def _drain(self) -> None:
        now = self.clock()
        try:
            frames = drain(self.bus, self.own_ids)
        except BUS_ERRORS as exc:
            self.sup.bus_error("receive", exc)
            return
        for msg in frames:
            self._on_frame(msg, now)

    def _send(self, msg: can.Message) -> None:
        try:
            self.bus.send(msg)
        except BUS_ERRORS as exc:
            self.result.tx_errors += 1
            self.sup.bus_error("send", exc)
            return
        if self.trace is not None:
            msg.timestamp = self.wall()
            self.trace(msg)

    def _send_command(self, u: float) -> None:
        self._send_valve(u, self.state == ControllerState.RUNNING)

    def _send_valve(self, u: float, enable: bool) -> None:
        """VALVE_CMD, preceded by SECOC_SYNC when one is due (SecOC on)."""
        codec = self.codec
        if codec.secured:
            if self._sync_left <= 0:
                self._sync_left = self._sync_every
                self._send(codec.encode_secoc_sync())
            self._sync_left -= 1
        self._send(codec.encode_valve_command(u, enable=enable, fb_counter=self.fb.pos_counter))

    def _send_status(self) -> None:
        self._send(self.codec.encode("CTRL_STATUS", {
            "state": int(self.sup.state), "fault_code": int(self.sup.fault),
            "overrun_count": self.result.overruns,
            "rx_error_count": sum(self.result.rx_bad.values()),
        }, saturate=True))

    def _events(self) -> bool:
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
        """CTRL_STATUS and telemetry on their decimations (CTRL_STATUS also on a change)."""
        p = self._periods
        enc = self.codec.encode
        if self._events() or k % p["CTRL_STATUS"] == 0:
            self._send_status()
        if self.step is None:
            return
        tel = rec.telemetry
        sigma, th1, th2, th3 = tel[_SIGMA], tel[_TH1], tel[_TH1 + 1], tel[_TH1 + 2]
        if k % p["CTRL_TELEM_TRACK"] == 1 % p["CTRL_TELEM_TRACK"]:
            self._send(enc("CTRL_TELEM_TRACK", {"tracking_error": _finite(rec.y - rec.y_d),
                                                "sigma": _finite(sigma)}, saturate=True))
        if th2 > 0.0 and k % p["CTRL_TELEM_THETA"] == 2 % p["CTRL_TELEM_THETA"]:
            self._send(enc("CTRL_TELEM_THETA", {"theta1_hat": th1, "theta2_hat": th2,
                                                "theta3_hat": th3}, saturate=True))
        if th2 > 0.0 and k % p["CTRL_TELEM_PHYS"] == 3 % p["CTRL_TELEM_PHYS"]:
            self._send(enc("CTRL_TELEM_PHYS", {"eta_hat": tel[_ETA_H], "beta_hat": tel[_BETA_H],
                                               "b_hat": tel[_B_H]}, saturate=True))

    # -- one tick ----------------------------------------------------------------------------

    def _tick(self, k: int, late: float) -> None:
        t0 = self.clock()
        t = k * self.dt
        self._k = k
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
            self.step = ControlStep(
                self.cfg, self.opts.controller, self.opts.gain_set, fb.y, self.opts.trajectory,
                realtime=self.opts.mode == "realtime", t0=t,
                latency_s=self.opts.latency_s if self.opts.mode == "lockstep" else 0.0,
            )
            bounds = self.step.controller.bounds()
            if all(n in bounds for n in _THETAS):
                sup.theta_bounds = (tuple(bounds[n][0] for n in _THETAS),
                                    tuple(bounds[n][1] for n in _THETAS))
        if control and self.step is not None:
            # an old sample (position or pressures) is not measured again, nor adapted on
            repeat = fb.pos_counter == self._used_counter or fb.t_pres < self._t_pres_used
            self._used_counter = fb.pos_counter
            self._t_pres_used = fb.t_pres
            p = fb.pressures
            if self.opts.mode == "realtime":  # which commands are in flight: timestamps
                lat = self.cfg.loop.bus_latency_s
                u = self.step(t, fb.y, p, t_sample=fb.pos_stamp - lat, t_now=self.wall(),
                              repeat=repeat)
            else:
                u = self.step(t, fb.y, p, repeat=repeat)
            rec = self.step.record
            tel = rec.telemetry
            u_ok = sup.command(k, t, u, rec.y - rec.y_d, tel[_TH1], tel[_TH1 + 1], tel[_TH1 + 2])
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
        self._send_command(u)
        if sup.state is ControllerState.STOPPING and not self.closing:  # an operator STOP
            sup.stopped(k, t)
        self._send_slow(k, rec)
        compute = self.clock() - t0
        self.writer.append((*rec.row(), late, compute, self.fb_age, float(sup.state),
                            float(sup.fault)))
        self.result.ticks += 1

    # -- the two ways to run -----------------------------------------------------------------

    def _wait_first_feedback(self) -> None:
        deadline = self.clock() + self.opts.start_timeout_s
        while self.clock() < deadline:
            if self.peer is not None:
                self.peer(self.clock())
            try:
                msg = recv_foreign(self.bus, self.own_ids, 0.01)
            except BUS_ERRORS as exc:  # nothing has moved yet: a clear error
                raise BusError(f"CAN receive failed before the start: {exc}") from exc
            if msg is not None:
                self._on_frame(msg, self.clock())
            if self.fb.t_pos > -math.inf and self.fb.t_pres > -math.inf:
                return
        raise BenchError(
            f"no valid POS_FB and PRES_FB within {self.opts.start_timeout_s:g} s: "
            "is the simulator (or the bench) on this bus?"
        )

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
                self._run_lockstep()
            else:
                self._run_realtime()
            if self.result.reason == "completed":
                sup.stop(self._k, self._k * self.dt, FaultCode.NONE, "run completed")
        except KeyboardInterrupt:
            self.closing = True
            self.result.reason = "interrupted"
            sup.stop(self._k, self._k * self.dt, FaultCode.OPERATOR_STOP, self.stop_message)
            raise
        except BenchError:
            self.closing = True
            self.result.reason = "error"
            raise
        except Exception as exc:  # a bug must not leave the valve driven
            self.closing = True
            self.result.reason = "internal error: " + traceback.format_exc()
            sup.trip(self._k, self._k * self.dt, FaultCode.INTERNAL,
                     f"internal error: {type(exc).__name__}: {exc}")
        finally:
            self.closing = True
            self._send_final()
            self.result.ticks = len(self.writer.log)  # rows == ticks, whatever interrupted
            self.result.wall_s = self.clock() - start
            self.result.log_path = self.writer.close()
        return self.result

    stop_message = "interrupted (SIGINT)"  # `rac run` sets the signal's name
    final_send_tries = 5

    def _send_final(self) -> None:
        """The safe command (enable off) and a last CTRL_STATUS, whatever ended the run."""
        sup = self.sup
        t = self._k * self.dt
        if sup.state not in (ControllerState.FAULT, ControllerState.SAFE,
                             ControllerState.STOPPING):
            sup.stop(self._k, t, FaultCode.NONE, "run ended")
        self.u = sup.safe_command
        sent = False
        for _ in range(self.final_send_tries):  # a full TX queue may drain: try a few times
            errors = self.result.tx_errors
            try:
                self._send_valve(sup.safe_command, False)
            except Exception as exc:
                self.result.tx_errors += 1
                self.sup.bus_error("send", exc)
            if self.result.tx_errors == errors:
                sent = True
                break
            self.sleep(self.dt)
        if not sent:  # the valve did not get the safe command: that is a FAULT, and loud
            sup.trip(self._k, t, FaultCode.INTERNAL, "final safe command not sent")
        else:
            sup.stopped(self._k, t)
        self._events()
        try:
            self._send_status()
        except Exception as exc:
            if self.event is not None:
                self.event(f"final status not sent: {exc!r}")

    def _run_realtime(self) -> None:
        self._wait_first_feedback()
        rate = FixedRate(self.dt, clock=self.clock, sleep=self.sleep, spin_s=self.opts.spin_s)
        if self.opts.sync_to_feedback:
            self._lock_in(rate)
        self._next_status = self.clock()
        while True:
            k = rate.wait()
            if k >= self.n_ticks:  # ticks skipped past the end are not the run's overruns
                self.result.overruns = rate.overruns - (k - self.n_ticks)
                break
            self.result.overruns = rate.overruns
            if self.peer is not None:
                self.peer(self.clock())
            self._drain()
            if self.opts.sync_to_feedback and not self._new_sample():
                self._await_sample(rate.deadline() - self.opts.sync_wait_margin_s)
            self.fb_age = self.wall() - self.fb.pos_stamp  # by the frame's receive timestamp
            if self.opts.sync_to_feedback:
                self._phase_lock(rate)
            self._tick(k, rate.lateness)
            self._maybe_status()

    def _lock_in(self, rate: FixedRate) -> None:
        """READY: phase-lock to the sensor frames for lock_in_s, valve disabled, before the
        first control tick; then restart the tick count at 0."""
        for _ in range(round(self.opts.lock_in_s / self.dt)):
            rate.wait()
            if self.peer is not None:
                self.peer(self.clock())
            self._drain()
            self.fb_age = self.wall() - self.fb.pos_stamp
            self._phase_lock(rate)
            self._send_valve(self.cfg.loop.safe_command, False)
        rate.restart()  # the next deadline is control tick 0

    def _new_sample(self) -> bool:
        """POS_FB and PRES_FB of a sample not used yet are in."""
        fb = self.fb
        return fb.pos_counter != self._used_counter and fb.t_pres >= fb.t_pos - 5e-4

    def _await_sample(self, until: float) -> None:
        """A late sample: wait for it (until the next deadline's margin) rather than control
        on the old one; the command would otherwise act a tick later than predicted."""
        while (left := until - self.clock()) > 0.0:
            msg = self._recv(left)
            if msg is None:
                return
            self._on_frame(msg, self.clock())
            if self._new_sample():
                return

    def _phase_lock(self, rate: FixedRate) -> None:
        """Shift the tick grid toward sync_offset_s after the newest POS_FB's arrival."""
        age = self.fb_age
        o = self.opts
        if not 0.0 <= age < 2.0 * self.dt:  # no recent frame: nothing to lock to
            return
        dt = self.dt
        # > 0: we tick too long after the sample; wrapped, since just before a sample is
        # also just after the previous one
        err = (age - o.sync_offset_s + 0.5 * dt) % dt - 0.5 * dt
        step = -o.sync_gain * err
        rate.shift(max(-o.sync_max_step_s, min(o.sync_max_step_s, step)))

    def _run_lockstep(self) -> None:
        """One step per simulator tick, once its POS_FB and PRES_FB are in.

        The tick is the one after the last, unless a SIM_STATUS came before the pair: then it
        is its sim_time (on the status cycle, and on every re-send). A re-send of the tick
        already stepped is answered with the same command, without stepping.
        """
        self._wait_first_feedback()
        t_first: float | None = None
        last_time: float | None = None
        pending = self.sim_time  # the time a SIM_STATUS gave the pair that follows it
        got_pos = got_pres = pending is not None
        k = 0
        self._next_status = self.clock()
        timeout = self.opts.lockstep_timeout_s
        spin = self.lockstep_spin
        dt = self.dt
        while k < self.n_ticks:
            if got_pos and got_pres:
                got_pos = got_pres = False
                if pending is None and last_time is not None:
                    pending = last_time + dt
                if pending is None:  # the first pair without its SIM_STATUS: wait for a re-send
                    continue
                if last_time is not None and abs(pending - last_time) < 0.5 * dt:
                    # the simulator re-sent a tick: answer, don't step
                    self.sup.apply_pending(self._k, self._k * dt)  # faults in the burst
                    if self.sup.state is not ControllerState.RUNNING:
                        self.u = self.sup.safe_command
                    self._send_command(self.u)
                else:
                    if t_first is None:
                        t_first = pending
                    # virtual time: the feedback is as fresh as the simulator's tick
                    self.fb.t_pos = self.fb.t_pres = self.clock()
                    self._tick(round((pending - t_first) / dt), 0.0)
                    last_time = pending
                    k += 1
                pending = None
                self._maybe_status()
                continue
            msg = self._recv(timeout, spin)
            if msg is None:  # a bus error (FAULT), or the simulator is gone (SAFE): no clock
                t = self._k * dt
                self.sup.apply_pending(self._k, t)
                self.sup.trip(self._k, t, FaultCode.RX_TIMEOUT,
                              f"lockstep: no frame from the simulator for {timeout:g} s",
                              latch=False)
                self.result.reason = self.sup.message
                self._events()
                return
            r = self._on_frame(msg, self.clock())
            if not r.ok:
                continue
            if r.name == "SIM_STATUS":
                pending, got_pos, got_pres = self.sim_time, False, False
            elif r.name == "POS_FB":
                got_pos = True
            elif r.name == "PRES_FB":
                got_pres = True

    def _maybe_status(self) -> None:
        """The console status line, every status_period_s."""
        if self.status is not None and self.clock() >= self._next_status:
            self._next_status += self.opts.status_period_s
            self.status(self.status_line())

    def status_line(self) -> str:
        r = self.result
        sup = self.sup
        fb = self.fb
        why = f"  [{sup.fault.name}] {sup.message}" if sup.fault else ""
        return (
            f"t {self.result.ticks * self.dt:7.2f} s  {sup.state.name:<8} y {1e3 * fb.y:8.3f} mm"
            f"  p1 {fb.p1 / 1e5:6.1f} p2 {fb.p2 / 1e5:6.1f} bar  u {self.u:+6.2f} V"
            f"  overruns {r.overruns}  rx bad {sum(r.rx_bad.values())}{why}"
        )

    def transitions(self) -> list[str]:
        """Every supervisor transition and warning of the run, in order, as text."""
        return [str(tr) for tr in sorted((*self.sup.transitions, *self.sup.warnings))]


def _finite(x: float) -> float:
    return x if math.isfinite(x) else 0.0


def print_status(line: str) -> None:
    """Status line on stderr, rewritten in place on a terminal."""
    end = "\r" if sys.stderr.isatty() else "\n"
    sys.stderr.write(line + end)
    sys.stderr.flush()
