"""The simulator node's catch-up after a stall: physics does not wait for a late process.

Real time: when a tick comes n > 1 periods after the last (the node, or ``rac demo``'s shared
loop, stalled), the plant first integrates the n - 1 missed ticks, the watchdog applied at
each, and those ticks' frames are not sent, as from a sensor node that stalled; never past
the run's last tick. The commands that came in meanwhile act from their receive stamps, as
the valve, a node of its own on the bench, would have applied them: the stall is one of the
sensors, not of the valve.

``StallCatchUp`` is a base of ``SimNode``; it uses the node's ``handle_frame``,
``_valve_command``, ``_advance`` and ``_advance_on_arrival`` and the attributes annotated
below.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from canbus.receive import drain

if TYPE_CHECKING:
    import can

    from sim_bus.faults import FaultInjector


class StallCatchUp:
    """``_catch_up``: the missed ticks, counted on a fixed grid of tick instants."""

    k: int
    dt: float
    bus: can.BusABC
    faults: FaultInjector | None
    held: float  # valve voltage of the newest valid command
    ticks_caught_up: int  # plant ticks integrated after a stall, unsent
    _own: frozenset[int]  # IDs this node sends (its echoes are not received)
    _grid: tuple[float, int] | None  # (clock time, k) of tick k
    _pending: int  # on-arrival: 1 while the published sample's tick is not integrated
    _t_sample: float  # on-arrival: clock time of the sample the plant stands at
    _arrival: float  # clock time the last accepted command arrived
    _arrivals: list[tuple[float, float]]  # on-arrival: (clock time, command) in this tick
    _last_command_at: float | None

    def _catch_up(self, now: float, limit: int | None) -> list[tuple[float, float]]:
        """Integrate the ticks missed since the last one (the plant keeps time with the
        clock), each command that came in meanwhile from its arrival; unsent: the node was
        not there to send. Returns the commands that arrived in the tick ending ``now``,
        (arrival, command), for that tick to apply.

        Missed ticks are counted on a fixed grid of tick instants (from the first tick, as
        ``FixedRate`` counts them), not by rounding each gap: a tick that wakes late after a
        skipped one would otherwise count twice. A tick before its grid instant re-anchors it.
        """
        grid = self._grid
        k = self.k + self._pending  # on-arrival: the pending tick is this one's to integrate
        if grid is None or now < grid[0] + (k - grid[1]) * self.dt:
            self._grid = (now, k)
            return []
        missed = grid[1] + int((now - grid[0]) / self.dt + 1e-6) - k
        if limit is not None:
            missed = min(missed, limit - 1 - k)
        if missed <= 0:
            return []
        timed = self._drain_timed()
        i = 0
        for j in range(missed, 0, -1):
            if self.faults is not None:
                self.faults.update(self.k)  # plant faults switch on their own tick
            t = now - j * self.dt  # next cycle: this tick starts at t; on arrival: ends at t
            if self._pending:  # the published sample's tick first, then the missed ones
                u = self._valve_command(t)
                while i < len(timed) and timed[i][0] < t:
                    self.held = timed[i][1]
                    self._last_command_at = t
                    self._arrivals.append(timed[i])
                    i += 1
                self._advance_on_arrival(u)
                self._t_sample = t
                self._pending = 1
            else:
                while i < len(timed) and timed[i][0] <= t:
                    self.held = timed[i][1]
                    self._last_command_at = t
                    i += 1
                self._advance(self._valve_command(t))
            self.ticks_caught_up += 1
        return timed[i:]

    def _drain_timed(self) -> list[tuple[float, float]]:
        """Every frame queued, handled; the valid commands as (arrival, command), the held
        command left as it was (the caller applies them in time)."""
        held = self.held
        timed = []
        for msg in drain(self.bus, self._own):
            if self.handle_frame(msg):
                timed.append((self._arrival, self.held))
        self.held = held
        return timed

