"""The controller's supervisor: a deterministic state machine, fed times and observations.

No I/O and no clock of its own: the loop calls it each tick with the tick index, the time and
what it saw (new valid feedback, the values, bad frames, overruns, the control output), so a
test drives it exactly as the loop does. States and fault codes are those of ``CTRL_STATUS``
(``dbc.codec.ControllerState``, ``FaultCode``)::

    INIT --feedback valid--> READY --arm()--> ARMED --next tick--> RUNNING
    RUNNING --stop()--> STOPPING --stopped()--> SAFE          (end of run, SIGINT, SIGTERM)
    any but FAULT --recoverable detection--> SAFE             (stale feedback)
    any --latched detection--> FAULT --reset()--> INIT        (everything else)
    SAFE --rearm()--> READY                                   (once feedback is valid)

Outside RUNNING the command is ``safe_command`` (``[loop] safe_command``). Every transition
is appended to ``transitions`` (tick, time, from, to, fault code, message); ``docs/safety.md``
lists each detection with its bound in ticks. The per-tick calls use plain floats and ints
and allocate nothing unless something happens.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from dbc.codec import ControllerState, FaultCode, Status

S = ControllerState
F = FaultCode

#: Decoder outcomes counted as E2E errors (a burst of them latches FAULT).
E2E_STATUSES = frozenset({Status.CRC_ERROR, Status.COUNTER_REPEAT, Status.COUNTER_JUMP,
                          Status.WRONG_LENGTH})


@dataclass(frozen=True, slots=True)
class SupervisorConfig:
    """Limits and bounds of the detections; SI units, bounds in ticks (docs/safety.md)."""

    auto_arm: bool = True  # `rac run`: arm as soon as READY (no operator enable yet)
    stale_ticks: int = 10  # no new valid POS_FB or PRES_FB for this many ticks -> SAFE
    e2e_burst: int = 5  # this many E2E errors ...
    e2e_window_ticks: int = 100  # ... within this many ticks -> FAULT
    overrun_burst: int = 100  # this many overruns (skipped deadlines) ...
    overrun_window_ticks: int = 1000  # ... within this many ticks -> FAULT
    position_limit: float = 0.15  # soft stroke limit |y| [m] (half stroke 0.165 m)
    pressure_min: float = -0.5e5  # plausible band of p1, p2, ps [Pa]
    pressure_max: float = 250e5
    tracking_limit: float = 0.01  # |y - y_d| [m] ...
    tracking_ticks: int = 10  # ... for this many consecutive ticks -> FAULT
    bound_warn_ticks: int = 2000  # an estimate at its projection bound this long: a warning

    def __post_init__(self) -> None:
        for name in ("stale_ticks", "e2e_burst", "e2e_window_ticks", "overrun_burst",
                     "overrun_window_ticks", "tracking_ticks", "bound_warn_ticks"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1")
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
                 theta_bounds: tuple[tuple[float, ...], tuple[float, ...]] | None = None
                 ) -> None:
        if not math.isfinite(safe_command):
            raise ValueError("safe_command must be finite")
        self.cfg = cfg or SupervisorConfig()
        self.safe_command = safe_command  # [V] outside RUNNING (LoopConfig.safe_command)
        self.theta_bounds = theta_bounds  # (lower, upper) of the estimates, for the warning
        self.state = S.INIT
        self.fault = F.NONE
        self.message = ""
        self.transitions: list[Transition] = []
        self.warnings: list[Transition] = []
        self._reset_counters()

    def _reset_counters(self) -> None:
        c = self.cfg
        self._since_pos = self._since_pres = 10**9  # ticks since the last new valid frame
        self._have_pos = self._have_pres = False
        self._e2e = _Burst(c.e2e_burst, c.e2e_window_ticks)
        self._overrun = _Burst(c.overrun_burst, c.overrun_window_ticks)
        self._overruns_seen = 0
        self._track_over = 0
        self._at_bound = 0
        self._pending: tuple[FaultCode, str] | None = None  # a detection between ticks
        self.e2e_errors = 0

    # -- transitions -------------------------------------------------------------------------

    @property
    def running(self) -> bool:
        return self.state is S.RUNNING

    def _go(self, tick: int, t: float, to: ControllerState, fault: FaultCode,
            message: str) -> None:
        self.transitions.append(Transition(tick, t, self.state, to, fault, message))
        self.state, self.fault, self.message = to, fault, message

    def trip(self, tick: int, t: float, fault: FaultCode, message: str,
             latch: bool = True) -> None:
        """A detection: FAULT (latched) or SAFE; a FAULT is never downgraded or overwritten."""
        if self.state is S.FAULT:
            return
        if latch:
            self._go(tick, t, S.FAULT, fault, message)
        elif self.state is not S.SAFE:
            self._go(tick, t, S.SAFE, fault, message)

    def arm(self, tick: int, t: float, message: str = "armed") -> bool:
        """Operator enable: READY -> ARMED; RUNNING follows on the next tick."""
        if self.state is not S.READY:
            return False
        self._go(tick, t, S.ARMED, F.NONE, message)
        return True

    def stop(self, tick: int, t: float, fault: FaultCode = F.NONE,
             message: str = "stop") -> None:
        """End of run or a signal: STOPPING (the loop sends the safe command, then stopped())."""
        if self.state not in (S.FAULT, S.SAFE, S.STOPPING):
            self._go(tick, t, S.STOPPING, fault, message)

    def stopped(self, tick: int, t: float) -> None:
        """The safe command is out: STOPPING -> SAFE."""
        if self.state is S.STOPPING:
            self._go(tick, t, S.SAFE, self.fault, self.message)

    def rearm(self, tick: int, t: float) -> bool:
        """SAFE -> READY once feedback is valid again (not from FAULT: that needs reset())."""
        if self.state is not S.SAFE or not self._feedback_valid():
            return False
        self._go(tick, t, S.READY, F.NONE, "re-armed after a safe stop")
        return True

    def reset(self, tick: int, t: float, message: str = "reset") -> bool:
        """Leave FAULT (or SAFE): back to INIT with every detection's history cleared."""
        if self.state not in (S.FAULT, S.SAFE):
            return False
        self._reset_counters()
        self._go(tick, t, S.INIT, F.NONE, message)
        return True

    # -- observations between ticks (any number per tick) ------------------------------------

    def frame_error(self, status: Status, name: str, tick: int) -> None:
        """A frame the decoder refused; E2E errors count toward the burst, the rest latch."""
        if status in E2E_STATUSES:
            self.e2e_errors += 1
            if self._e2e.add(tick) and self._pending is None:
                c = self.cfg
                self._pending = (F.E2E_ERROR, f"{c.e2e_burst} E2E errors within "
                                 f"{c.e2e_window_ticks} ticks (last: {name} {status.name})")
        elif name in ("POS_FB", "PRES_FB", "PRES_TANK_FB") and self._pending is None:
            code = F.NOT_FINITE if status is Status.NOT_FINITE else F.SENSOR_FAULT
            self._pending = (code, f"{name}: {status.name}")

    def sensor_status(self, name: str, status: int) -> None:
        """A valid feedback frame whose own status field is not OK (0)."""
        if self._pending is None:
            self._pending = (F.SENSOR_FAULT, f"{name} reports sensor status {status}")

    def bus_error(self, where: str, exc: BaseException) -> None:
        """A python-can exception on send or receive (CanError, OSError): FAULT next tick."""
        if self._pending is None or self._pending[0] is not F.INTERNAL:
            self._pending = (F.INTERNAL, f"CAN error on {where}: {type(exc).__name__}: {exc}")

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

    def tick(self, tick: int, t: float, new_pos: bool, new_pres: bool, y: float,
             p1: float, p2: float, ps: float, overruns: int = 0) -> bool:
        """Start of a tick, before the control step: feedback checks and the state walk.

        ``new_pos``/``new_pres``: a new valid POS_FB/PRES_FB came since the last tick;
        ``overruns``: the loop's total so far. Returns True when the loop may control.
        """
        c = self.cfg
        if new_pos:
            self._since_pos = 0
            self._have_pos = True
        else:
            self._since_pos += 1
        if new_pres:
            self._since_pres = 0
            self._have_pres = True
        else:
            self._since_pres += 1
        if self._pending is not None:
            self.apply_pending(tick, t)
        if overruns > self._overruns_seen:
            burst = self._overrun
            fired = False
            for _ in range(min(overruns - self._overruns_seen, burst.n)):
                fired = burst.add(tick) or fired
            self._overruns_seen = overruns
            if fired:
                self.trip(tick, t, F.OVERRUN, f"{burst.n} overruns within {burst.window} ticks")
        state = self.state
        if state is S.FAULT:
            return False
        if self._have_pos and self._have_pres:
            if not (-c.position_limit <= y <= c.position_limit):
                code = F.NOT_FINITE if y != y else F.POSITION_LIMIT
                self.trip(tick, t, code, f"position {y * 1e3:.3f} mm beyond the soft limit "
                          f"+-{c.position_limit * 1e3:.1f} mm")
                return False
            lo, hi = c.pressure_min, c.pressure_max
            if not (lo <= p1 <= hi and lo <= p2 <= hi and lo <= ps <= hi):
                bad = any(v != v for v in (p1, p2, ps))
                self.trip(tick, t, F.NOT_FINITE if bad else F.PRESSURE_LIMIT,
                          f"pressures p1 {p1 / 1e5:.1f} p2 {p2 / 1e5:.1f} ps {ps / 1e5:.1f} bar "
                          f"outside {lo / 1e5:.1f}..{hi / 1e5:.1f} bar")
                return False
        valid = self._since_pos < c.stale_ticks and self._since_pres < c.stale_ticks
        if state is S.RUNNING:
            if not valid:
                which = "POS_FB" if self._since_pos >= c.stale_ticks else "PRES_FB"
                self.trip(tick, t, F.RX_TIMEOUT,
                          f"no valid {which} for {c.stale_ticks} ticks", latch=False)
                return False
            return True
        if state is S.INIT and valid:
            self._go(tick, t, S.READY, F.NONE, "feedback valid")
        if self.state is S.READY and c.auto_arm and valid:
            self._go(tick, t, S.ARMED, F.NONE, "armed automatically (rac run)")
        if self.state is S.ARMED:  # armed on an earlier tick, or just now: run at once
            if valid:
                self._go(tick, t, S.RUNNING, F.NONE, "running")
                return True
            self._go(tick, t, S.READY, F.NONE, "feedback lost while armed")
        return False

    def command(self, tick: int, t: float, u: float, e_y: float, th1: float = math.nan,
                th2: float = math.nan, th3: float = math.nan) -> float:
        """After the control step: check its output, the tracking error e_y = y - y_d [m] and
        the estimates (projection-bound warning); return the command to send."""
        c = self.cfg
        if u != u or u in (math.inf, -math.inf):
            self.trip(tick, t, F.NOT_FINITE, f"controller output {u}")
            return self.safe_command
        if abs(e_y) > c.tracking_limit:  # nan compares False: a nan reference is not tracked
            self._track_over += 1
            if self._track_over >= c.tracking_ticks:
                self.trip(tick, t, F.POSITION_LIMIT,
                          f"tracking error {e_y * 1e3:.3f} mm beyond "
                          f"{c.tracking_limit * 1e3:.1f} mm for {c.tracking_ticks} ticks")
                return self.safe_command
        else:
            self._track_over = 0
        b = self.theta_bounds
        if b is not None:
            lo, hi = b
            tol = 1e-9
            if (th1 <= lo[0] * (1.0 + tol) or th1 >= hi[0] * (1.0 - tol)
                    or th2 <= lo[1] * (1.0 + tol) or th2 >= hi[1] * (1.0 - tol)
                    or th3 <= lo[2] * (1.0 + tol) or th3 >= hi[2] * (1.0 - tol)):
                self._at_bound += 1
                if self._at_bound == c.bound_warn_ticks:
                    self.warnings.append(Transition(
                        tick, t, self.state, self.state, F.NONE,
                        f"an estimate has sat at its projection bound for {c.bound_warn_ticks}"
                        f" ticks: theta_hat ({th1:.4g}, {th2:.4g}, {th3:.4g})"))
            else:
                self._at_bound = 0
        return u if self.state is S.RUNNING else self.safe_command
