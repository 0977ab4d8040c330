"""The controller's supervisor: a deterministic state machine, fed times and observations.

No I/O and no clock of its own: the loop calls it each tick with the tick index, the time and
what it saw (its ``Feedback``, bad frames, overruns, the control output), so a test drives it
exactly as the loop does. States and fault codes are those of ``CTRL_STATUS``
(``dbc.enums.ControllerState``, ``FaultCode``)::

    INIT --feedback valid, supply up--> READY --arm()--> ARMED --feedback valid--> RUNNING
    READY --supply low--> INIT
    RUNNING --stop()--> STOPPING --stopped()--> SAFE          (end of run, SIGINT, SIGTERM)
    any but FAULT --recoverable detection--> SAFE             (stale feedback)
    any --latched detection--> FAULT --reset()--> INIT        (everything else)
    SAFE --rearm()--> READY                                   (once feedback is valid)

``auto_arm`` arms the first READY of the supervisor's life only: after a stop or a fault,
running again takes an operator ARM. Operator requests (``OPERATOR_CMD``, :meth:`operator`)
act at the start of the next tick: ARM (READY -> ARMED), STOP (-> STOPPING), RESET (FAULT or
SAFE -> INIT). Outside RUNNING the command is ``safe_command`` (``[loop] safe_command``).
Every transition is appended to ``transitions`` (tick, time, from, to, fault code, message);
``docs/safety.md`` lists each detection with its bound in ticks. The per-tick calls use plain
floats and ints and allocate nothing unless something happens.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from bench.feedback import Feedback
from dbc.enums import ControllerState, FaultCode, OperatorRequest, Status

#: Decoder outcomes counted as E2E errors (a burst of them latches FAULT).
E2E_STATUSES = frozenset({Status.CRC_ERROR, Status.COUNTER_REPEAT, Status.COUNTER_JUMP,
                          Status.WRONG_LENGTH})


@dataclass(frozen=True, slots=True)
class SupervisorConfig:
    """Limits and bounds of the detections; SI units, bounds in ticks (docs/safety.md)."""

    auto_arm: bool = True  # arm the first READY without an operator ARM (`rac run --arm`)
    stale_ticks: int = 10  # no new valid POS_FB or PRES_FB for this many ticks -> SAFE
    rx_miss_burst: int = 50  # ticks without a new POS_FB and PRES_FB (shorter gaps) ...
    rx_miss_window_ticks: int = 200  # ... within this many ticks -> FAULT (RX_JITTER)
    e2e_burst: int = 5  # this many E2E errors ...
    e2e_window_ticks: int = 100  # ... within this many ticks -> FAULT
    overrun_burst: int = 100  # this many overruns (skipped deadlines) ...
    overrun_window_ticks: int = 1000  # ... within this many ticks -> FAULT
    position_limit: float = 0.15  # soft stroke limit |y| [m] (half stroke 0.165 m)
    pressure_min: float = -0.5e5  # plausible band of p1, p2, ps [Pa]
    pressure_max: float = 250e5
    tracking_limit: float = 0.01  # |y - y_d| [m] ...
    tracking_ticks: int = 10  # ... for this many consecutive ticks -> FAULT
    supply_min: float = 35e5  # supply pressure ps below this [Pa] ...
    supply_ticks: int = 20  # ... for this many PRES_FB in a row: FAULT (armed), else not READY
    freeze_ticks: int = 10  # commands of this many ticks averaging |u| >= freeze_u_min ...
    freeze_u_min: float = 1.0  # [V] ... with POS_FB bit-identical throughout -> FAULT
    freeze_lag_ticks: int = 3  # ticks from a command to the first sample it moves (bus, valve)
    bound_warn_ticks: int = 2000  # an estimate at its projection bound this long: a warning

    def __post_init__(self) -> None:
        for name in ("stale_ticks", "rx_miss_burst", "rx_miss_window_ticks", "e2e_burst",
                     "e2e_window_ticks", "overrun_burst", "overrun_window_ticks",
                     "tracking_ticks", "supply_ticks", "freeze_ticks", "bound_warn_ticks"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1")
        if self.freeze_lag_ticks < 0:
            raise ValueError("freeze_lag_ticks must be >= 0")
        if not self.freeze_u_min > 0.0:
            raise ValueError("freeze_u_min must be > 0")
        if not self.supply_min < self.pressure_max:
            raise ValueError("supply_min must be < pressure_max")
        if not self.position_limit > 0.0:
            raise ValueError("position_limit must be > 0")
        if not self.pressure_min < self.pressure_max:
            raise ValueError("pressure_min must be < pressure_max")
        if not self.tracking_limit > 0.0:
            raise ValueError("tracking_limit must be > 0")


class Transition(NamedTuple):
    """One state change (or, with ``to == frm``, a warning)."""

    tick: int
    t: float  # [s]
    frm: ControllerState
    to: ControllerState
    fault: FaultCode
    message: str

    def __str__(self) -> str:
        arrow = f"{self.frm.name} -> {self.to.name}" if self.to != self.frm else "WARNING"
        code = f" [{self.fault.name}]" if self.fault else ""
        return f"tick {self.tick} t {self.t:.3f} s: {arrow}{code} {self.message}"


class _Burst:
    """True when ``n`` events fall within ``window`` ticks (a ring of the last n ticks)."""

    __slots__ = ("_i", "_ring", "n", "window")

    def __init__(self, n: int, window: int) -> None:
        self.n, self.window = n, window
        self._ring = [-(10**12)] * n
        self._i = 0

    def add(self, tick: int) -> bool:
        ring = self._ring
        ring[self._i] = tick
        self._i = (self._i + 1) % self.n
        return tick - ring[self._i] < self.window  # ring[_i] is now the oldest of the n


class Supervisor:
    """States, detections and the command gate of one run; see the module docstring."""

    def __init__(self, cfg: SupervisorConfig | None = None, safe_command: float = 0.0,
                 estimate_bounds: tuple[tuple[str, int, float, float], ...] = ()) -> None:
        if not math.isfinite(safe_command):
            raise ValueError("safe_command must be finite")
        self.cfg = cfg or SupervisorConfig()
        self.safe_command = safe_command  # [V] outside RUNNING (LoopConfig.safe_command)
        # (name, index in the controller's telemetry, lower, upper) of each adapted estimate's
        # projection box (``Controller.bounds()``), for the warning
        self.estimate_bounds = estimate_bounds
        self.state = ControllerState.INIT
        self.fault = FaultCode.NONE
        self.message = ""
        self.transitions: list[Transition] = []
        self.warnings: list[Transition] = []
        self.runs = 0  # times RUNNING was entered (the loop starts a new control step on each)
        self._auto_armed = False  # auto_arm arms once per supervisor, never after a stop
        # request of the last valid OPERATOR_CMD (requests act on a change)
        self._op_last = OperatorRequest.NONE
        self._requests: list[OperatorRequest] = []  # operator requests for the next tick
        n = self.cfg.freeze_ticks + self.cfg.freeze_lag_ticks
        self._u_ring = [0.0] * n  # |u| of the last n commands in RUNNING (freeze check)
        self._u_i = 0
        self._reset_counters()

    def _reset_counters(self) -> None:
        c = self.cfg
        self._since_pos = self._since_pres = 10**9  # ticks since the last new valid frame
        self._have_pos = self._have_pres = False
        self._e2e = _Burst(c.e2e_burst, c.e2e_window_ticks)
        self._overrun = _Burst(c.overrun_burst, c.overrun_window_ticks)
        self._overruns_seen = 0
        self._miss = _Burst(c.rx_miss_burst, c.rx_miss_window_ticks)
        self._supply_low = 0  # PRES_FB in a row with ps < supply_min
        self._y_prev = math.nan
        self._frozen = 0  # new POS_FB in a row bit-identical to the one before
        self._track_over = 0
        self._at_bound = 0
        self._pending: tuple[FaultCode, str] | None = None  # a detection between ticks
        self.e2e_errors = 0

    # -- transitions -------------------------------------------------------------------------

    @property
    def running(self) -> bool:
        return self.state is ControllerState.RUNNING

    def _go(self, tick: int, t: float, to: ControllerState, fault: FaultCode,
            message: str) -> None:
        self.transitions.append(Transition(tick, t, self.state, to, fault, message))
        self.state, self.fault, self.message = to, fault, message
        if to is ControllerState.RUNNING:
            self.runs += 1
            ring = self._u_ring
            for i in range(len(ring)):  # no command of an earlier run counts
                ring[i] = 0.0

    def _warn(self, tick: int, t: float, message: str) -> None:
        self.warnings.append(Transition(tick, t, self.state, self.state, FaultCode.NONE, message))

    def trip(self, tick: int, t: float, fault: FaultCode, message: str,
             latch: bool = True) -> None:
        """A detection: FAULT (latched) or SAFE; a FAULT is never downgraded or overwritten."""
        if self.state is ControllerState.FAULT:
            return
        if latch:
            self._go(tick, t, ControllerState.FAULT, fault, message)
        elif self.state is not ControllerState.SAFE:
            self._go(tick, t, ControllerState.SAFE, fault, message)

    def arm(self, tick: int, t: float, message: str = "armed") -> bool:
        """Operator enable: READY -> ARMED; RUNNING follows on the next tick."""
        if self.state is not ControllerState.READY:
            return False
        self._go(tick, t, ControllerState.ARMED, FaultCode.NONE, message)
        return True

    def stop(self, tick: int, t: float, fault: FaultCode = FaultCode.NONE,
             message: str = "stop") -> None:
        """End of run or a signal: STOPPING (the loop sends the safe command, then stopped())."""
        if self.state not in (ControllerState.FAULT, ControllerState.SAFE,
                              ControllerState.STOPPING):
            self._go(tick, t, ControllerState.STOPPING, fault, message)

    def stopped(self, tick: int, t: float) -> None:
        """The safe command is out: STOPPING -> SAFE."""
        if self.state is ControllerState.STOPPING:
            self._go(tick, t, ControllerState.SAFE, self.fault, self.message)

    def rearm(self, tick: int, t: float) -> bool:
        """SAFE -> READY once feedback is valid again (not from FAULT: that needs reset())."""
        if self.state is not ControllerState.SAFE or not self._feedback_valid():
            return False
        self._go(tick, t, ControllerState.READY, FaultCode.NONE, "re-armed after a safe stop")
        return True

    def reset(self, tick: int, t: float, message: str = "reset") -> bool:
        """Leave FAULT (or SAFE): back to INIT with every detection's history cleared."""
        if self.state not in (ControllerState.FAULT, ControllerState.SAFE):
            return False
        self._reset_counters()
        self._go(tick, t, ControllerState.INIT, FaultCode.NONE, message)
        return True

    def operator(self, request: int) -> None:
        """A valid OPERATOR_CMD: a request acts once, when it differs from the last frame's
        (a request held over several frames does not repeat); applied at the next tick."""
        if request == self._op_last:
            return
        self._op_last = OperatorRequest(request)
        if request != OperatorRequest.NONE:
            self._requests.append(OperatorRequest(request))

    def _apply_requests(self, tick: int, t: float) -> None:
        """Operator requests in the order they came; one that does not apply is a warning."""
        for req in self._requests:
            state = self.state
            if req is OperatorRequest.ARM:
                if not self.arm(tick, t, "armed by the operator"):
                    if state in (ControllerState.FAULT, ControllerState.SAFE):
                        why = "RESET first"
                    elif state is ControllerState.INIT:
                        why = "feedback or supply not ready"
                    else:
                        why = "already armed"
                    self._warn(tick, t, f"operator ARM ignored in {state.name}: {why}")
            elif req is OperatorRequest.STOP:
                if state in (ControllerState.FAULT, ControllerState.SAFE, ControllerState.STOPPING):
                    self._warn(tick, t, f"operator STOP: already {state.name}")
                else:
                    self.stop(tick, t, FaultCode.OPERATOR_STOP, "stopped by the operator")
            elif not self.reset(tick, t, "reset by the operator"):
                self._warn(tick, t, f"operator RESET ignored in {state.name}: nothing to reset")
        self._requests.clear()

    # -- observations between ticks (any number per tick) ------------------------------------

    def frame_error(self, status: Status, name: str, tick: int) -> None:
        """A frame the decoder refused; E2E errors count toward the burst, the rest latch."""
        if status in E2E_STATUSES:
            self.e2e_errors += 1
            if self._e2e.add(tick) and self._pending is None:
                c = self.cfg
                self._pending = (FaultCode.E2E_ERROR, f"{c.e2e_burst} E2E errors within "
                                 f"{c.e2e_window_ticks} ticks (last: {name} {status.name})")
        elif name in ("POS_FB", "PRES_FB", "PRES_TANK_FB") and self._pending is None:
            code = FaultCode.NOT_FINITE if status is Status.NOT_FINITE else FaultCode.SENSOR_FAULT
            self._pending = (code, f"{name}: {status.name}")

    def sensor_status(self, name: str, status: int) -> None:
        """A valid feedback frame whose own status field is not OK (0)."""
        if self._pending is None:
            self._pending = (FaultCode.SENSOR_FAULT, f"{name} reports sensor status {status}")

    def bus_error(self, where: str, exc: BaseException) -> None:
        """A python-can exception on send or receive (CanError, OSError): FAULT next tick."""
        if self._pending is None or self._pending[0] is not FaultCode.INTERNAL:
            self._pending = (FaultCode.INTERNAL,
                             f"CAN error on {where}: {type(exc).__name__}: {exc}")

    def report(self, fault: FaultCode, message: str) -> None:
        """A detection between ticks by the node's receiving side (another controller on the
        bus, a SecOC session the valve refuses: ``bench.intake``): FAULT next tick."""
        if self._pending is None:
            self._pending = (fault, message)

    def apply_pending(self, tick: int, t: float) -> None:
        """Trip on a detection reported between ticks (tick() does this first thing)."""
        if self._pending is not None:
            code, msg = self._pending
            self._pending = None
            self.trip(tick, t, code, msg)

    # -- per tick ----------------------------------------------------------------------------

    def _feedback_valid(self) -> bool:
        n = self.cfg.stale_ticks
        return self._since_pos < n and self._since_pres < n

    def tick(self, tick: int, t: float, fb: Feedback, overruns: int = 0) -> bool:
        """Start of a tick, before the control step: feedback checks and the state walk.

        ``fb``: the newest valid feedback (``fb.new_pos``/``fb.new_pres``: a new valid
        POS_FB/PRES_FB came since the last tick); ``overruns``: the loop's total so far.
        Returns True when the loop may control.
        """
        c = self.cfg
        new_pos, new_pres, y = fb.new_pos, fb.new_pres, fb.y
        p1, p2, ps = fb.p1, fb.p2, fb.ps
        if new_pos:
            self._since_pos = 0
            self._have_pos = True
            if y == self._y_prev:
                self._frozen += 1
            else:
                self._frozen = 0
                self._y_prev = y
        else:
            self._since_pos += 1
        if new_pres:
            self._since_pres = 0
            self._have_pres = True
            self._supply_low = self._supply_low + 1 if ps < c.supply_min else 0
        else:
            self._since_pres += 1
        if self._pending is not None:
            self.apply_pending(tick, t)
        if self._requests:
            self._apply_requests(tick, t)
        # jitter counts only while the valve is driven: waiting in READY for an operator ARM,
        # a neighbour's load (a `rac ctl` starting on a 2-core PC) must not latch a FAULT
        if (not (new_pos and new_pres)
                and self.state in (ControllerState.ARMED, ControllerState.RUNNING)
                and self._since_pos < c.stale_ticks and self._since_pres < c.stale_ticks
                and self._miss.add(tick)):
            self.trip(tick, t, FaultCode.RX_JITTER,
                      f"{c.rx_miss_burst} ticks without a new POS_FB and "
                      f"PRES_FB within {c.rx_miss_window_ticks} ticks")
        if overruns > self._overruns_seen:
            burst = self._overrun
            fired = False
            for _ in range(min(overruns - self._overruns_seen, burst.n)):
                fired = burst.add(tick) or fired
            self._overruns_seen = overruns
            if fired:
                self.trip(tick, t, FaultCode.OVERRUN,
                          f"{burst.n} overruns within {burst.window} ticks")
        state = self.state
        if state is ControllerState.FAULT:
            return False
        if self._have_pos and self._have_pres:
            if not (-c.position_limit <= y <= c.position_limit):
                code = FaultCode.NOT_FINITE if y != y else FaultCode.POSITION_LIMIT
                self.trip(tick, t, code, f"position {y * 1e3:.3f} mm beyond the soft limit "
                          f"+-{c.position_limit * 1e3:.1f} mm")
                return False
            lo, hi = c.pressure_min, c.pressure_max
            if not (lo <= p1 <= hi and lo <= p2 <= hi and lo <= ps <= hi):
                bad = any(v != v for v in (p1, p2, ps))
                self.trip(tick, t, FaultCode.NOT_FINITE if bad else FaultCode.PRESSURE_LIMIT,
                          f"pressures p1 {p1 / 1e5:.1f} p2 {p2 / 1e5:.1f} ps {ps / 1e5:.1f} bar "
                          f"outside {lo / 1e5:.1f}..{hi / 1e5:.1f} bar")
                return False
        supply_low = self._supply_low >= c.supply_ticks
        if supply_low and state in (ControllerState.ARMED, ControllerState.RUNNING):
            self.trip(tick, t, FaultCode.SUPPLY_LOW, f"supply pressure {ps / 1e5:.1f} bar below "
                      f"{c.supply_min / 1e5:.1f} bar for {c.supply_ticks} samples")
            return False
        if (state is ControllerState.RUNNING and self._frozen >= len(self._u_ring)
                and self._frozen_u()):
            self.trip(tick, t, FaultCode.SENSOR_FAULT,
                      f"position unchanged at {y * 1e3:.4f} mm for "
                      f"{self._frozen + 1} samples under a mean valve command >= "
                      f"{c.freeze_u_min:g} V: position sensor frozen (or valve not moving)")
            return False
        valid = self._since_pos < c.stale_ticks and self._since_pres < c.stale_ticks
        if state is ControllerState.RUNNING:
            if not valid:
                which = "POS_FB" if self._since_pos >= c.stale_ticks else "PRES_FB"
                self.trip(tick, t, FaultCode.RX_TIMEOUT,
                          f"no valid {which} for {c.stale_ticks} ticks", latch=False)
                return False
            return True
        if state is ControllerState.INIT and valid and self._supply_low == 0:
            self._go(tick, t, ControllerState.READY, FaultCode.NONE, "feedback valid")
        elif state is ControllerState.READY and supply_low:
            self._go(tick, t, ControllerState.INIT, FaultCode.NONE,
                     f"supply pressure {ps / 1e5:.1f} bar below "
                     f"{c.supply_min / 1e5:.1f} bar: not ready")
        if self.state is ControllerState.READY and c.auto_arm and not self._auto_armed and valid:
            self._auto_armed = True
            self._go(tick, t, ControllerState.ARMED, FaultCode.NONE,
                     "armed automatically (rac run --arm auto)")
        if self.state is ControllerState.ARMED:  # armed earlier, or just now: run at once
            if valid:
                self._go(tick, t, ControllerState.RUNNING, FaultCode.NONE, "running")
                return True
            self._go(tick, t, ControllerState.READY, FaultCode.NONE, "feedback lost while armed")
        return False

    def _frozen_u(self) -> bool:
        """The oldest freeze_ticks commands of the ring (all old enough to have moved the
        piston by now) average |u| >= freeze_u_min."""
        c = self.cfg
        ring, i, n = self._u_ring, self._u_i, c.freeze_ticks
        total = 0.0
        for j in range(n):
            total += ring[(i + j) % len(ring)]
        return total >= n * c.freeze_u_min

    def command(self, tick: int, t: float, u: float, e_y: float,
                telemetry: tuple[float, ...] = ()) -> float:
        """After the control step: check its output, the tracking error e_y = y - y_d [m] and
        the estimates in ``telemetry`` (projection-bound warning); return the command to
        send."""
        c = self.cfg
        if u != u or u in (math.inf, -math.inf):
            self.trip(tick, t, FaultCode.NOT_FINITE, f"controller output {u}")
            return self.safe_command
        if abs(e_y) > c.tracking_limit:  # nan compares False: a nan reference is not tracked
            self._track_over += 1
            if self._track_over >= c.tracking_ticks:
                self.trip(tick, t, FaultCode.TRACKING_ERROR,
                          f"tracking error {e_y * 1e3:.3f} mm beyond "
                          f"{c.tracking_limit * 1e3:.1f} mm for {c.tracking_ticks} ticks")
                return self.safe_command
        else:
            self._track_over = 0
        if self.estimate_bounds and telemetry:
            at = ""
            for name, i, lo, hi in self.estimate_bounds:
                x = telemetry[i]
                tol = 1e-9 * (hi - lo)
                if x <= lo + tol or x >= hi - tol:
                    at = f"{at}, {name} {x:.4g}" if at else f"{name} {x:.4g}"
            if at:
                self._at_bound += 1
                if self._at_bound == c.bound_warn_ticks:
                    self.warnings.append(Transition(
                        tick, t, self.state, self.state, FaultCode.NONE,
                        f"an estimate has sat at its projection bound for {c.bound_warn_ticks}"
                        f" ticks: {at}"))
            else:
                self._at_bound = 0
        if self.state is not ControllerState.RUNNING:
            return self.safe_command
        self._u_ring[self._u_i] = abs(u)
        self._u_i = (self._u_i + 1) % len(self._u_ring)
        return u
