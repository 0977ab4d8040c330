"""The simulator node's catch-up after a stall: physics does not wait for a late process.

Real time: when a tick comes n > 1 periods after the last (the node, or ``rac demo``'s shared
loop, stalled), the plant first integrates the n - 1 missed ticks with the command that was
acting (the watchdog applied at each), and those ticks' frames are not sent, as from a sensor
node that stalled; never past the run's last tick.

``StallCatchUp`` is a base of ``SimNode``; it uses the node's ``_valve_command``, ``_advance``
and ``_advance_on_arrival`` and the attributes annotated below.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from sim_bus.faults import FaultInjector


class StallCatchUp:
    """``_catch_up``: the missed ticks, counted on a fixed grid of tick instants."""

    k: int
    dt: float
    faults: FaultInjector | None
    ticks_caught_up: int  # plant ticks integrated after a stall, unsent
    _grid: tuple[float, int] | None  # (clock time, k) of tick k
    _pending: int  # on-arrival: 1 while the published sample's tick is not integrated
    _t_sample: float  # on-arrival: clock time of the sample the plant stands at

    def _catch_up(self, now: float, limit: int | None) -> None:
        """Integrate the ticks missed since the last one (the plant keeps time with the
        clock) with the command acting at each; unsent: the node was not there to send.

        Missed ticks are counted on a fixed grid of tick instants (from the first tick, as
        ``FixedRate`` counts them), not by rounding each gap: a tick that wakes late after a
        skipped one would otherwise count twice. A tick before its grid instant re-anchors it.
        """
        grid = self._grid
        k = self.k + self._pending  # on-arrival: the pending tick is this one's to integrate
        if grid is None or now < grid[0] + (k - grid[1]) * self.dt:
            self._grid = (now, k)
            return
        missed = grid[1] + int((now - grid[0]) / self.dt + 1e-6) - k
        if limit is not None:
            missed = min(missed, limit - 1 - k)
        for j in range(missed, 0, -1):
            if self.faults is not None:
                self.faults.update(self.k)  # plant faults switch on their own tick
            u = self._valve_command(now - j * self.dt)
            if self._pending:  # the published sample's tick first, then the missed ones
                self._advance_on_arrival(u)
                self._pending = 1
            else:
                self._advance(u)
            self.ticks_caught_up += 1
        if missed > 0 and self._pending:
            self._t_sample = now - self.dt  # the tick left to integrate ends now
