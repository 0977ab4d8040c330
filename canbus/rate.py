"""A fixed-rate ticker on absolute deadlines, with an injectable clock.

Deadlines advance by exactly one period (``due += period``), so a late wake-up never adds up.
Overrun policy: when the loop wakes after the *next* deadline has already passed, the missed
ticks are counted as overruns and skipped; the ticker re-aligns to the next deadline on the
original grid. It never bursts to catch up: a valve command computed for a stale instant is
worse than one tick without a new command.
"""

from __future__ import annotations

import time
from collections.abc import Callable


class FixedRate:
    """Call :meth:`wait` once per tick; it returns when the tick is due.

    clock() -> seconds (monotonic), sleep(s) and spin_s (the last stretch before a deadline
    is spent polling the clock, because sleep() wakes late by up to a timer slack).
    """

    def __init__(
        self,
        period: float,
        clock: Callable[[], float] = time.perf_counter,
        sleep: Callable[[float], None] = time.sleep,
        spin_s: float = 200e-6,
    ) -> None:
        if not period > 0.0:
            raise ValueError("period must be > 0")
        self.period = period
        self.clock = clock
        self.sleep = sleep
        self.spin_s = spin_s
        self.start = clock()
        self.tick = 0  # index of the deadline we wait for next
        self.overruns = 0  # deadlines skipped because the loop was a whole period late
        self.lateness = 0.0  # of the last tick: wake-up time minus its deadline [s]
        self.max_lateness = 0.0

    def shift(self, seconds: float) -> None:
        """Move the deadline grid (phase-locking to a sensor's sample instants)."""
        self.start += seconds

    def restart(self) -> None:
        """Count from here: the next deadline becomes tick 0, with no overruns so far."""
        self.start = self.deadline()
        self.tick = 0
        self.overruns = 0

    def deadline(self, tick: int | None = None) -> float:
        return self.start + (self.tick if tick is None else tick) * self.period

    def wait(self) -> int:
        """Block until the next deadline; return the tick index that is due now."""
        due = self.deadline()
        now = self.clock()
        remaining = due - now
        if remaining > self.spin_s:
            self.sleep(remaining - self.spin_s)
        while self.clock() < due - 1e-9:  # 1 ns slack: float round-off must not hang a spin
            pass
        now = self.clock()
        late = now - due
        if late >= self.period:  # the next deadline is gone too: skip, never burst
            missed = int(late // self.period)
            self.overruns += missed
            self.tick += missed
            late -= missed * self.period
        self.lateness = late
        if late > self.max_lateness:
            self.max_lateness = late
        due_tick = self.tick
        self.tick += 1
        return due_tick
