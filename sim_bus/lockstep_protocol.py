"""The simulator node's side of the lockstep protocol (docs/architecture.md, "The bench on
the bus"): both nodes in virtual time, one plant tick per answered feedback.

Per tick k send ``SIM_STATUS`` (``sim_time = k*dt``) on its DBC cycle, the tank frame on its
decimation, then ``POS_FB`` and ``PRES_FB``; wait for a valid ``VALVE_CMD`` whose
``fb_counter`` is the alive counter of the ``POS_FB`` just sent (others are stale: ignored and
counted); re-send tick k (same values, new alive counters, so a new expected ``fb_counter``),
always with its ``SIM_STATUS`` first, every ``resend_s`` without an answer; then apply, step,
k += 1; the command acts ``latency_s`` after the sample, inside the tick
(``sim_bus.latency.DelayedCommand``, as offline). A feedback pair without a ``SIM_STATUS``
before it is the tick after the last one; with one it is the tick of its ``sim_time``, so the
controller answers a re-send of a tick it has already stepped without stepping again.

``LockstepProtocol`` is a base of ``SimNode``; it uses the node's ``_sample``, ``_send_tick``,
``handle_frame`` and ``_advance`` and the attributes annotated below.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import can

from canbus.receive import recv_foreign

if TYPE_CHECKING:
    from canbus.spin import AdaptiveSpin

POLL_S = 0.05  # lockstep: longest blocking receive, so a stop request is seen this fast [s]


class LockstepProtocol:
    """``lockstep_tick``: one tick of the protocol above."""

    bus: can.BusABC
    resend_s: float
    resends: int
    held: float
    lockstep_spin: AdaptiveSpin
    _own: frozenset[int]
    _now: float
    _last_command_at: float | None
    _clock: Callable[[], float]

    def lockstep_tick(self, stop: Callable[[], bool] | None = None) -> bool:
        """One lockstep tick: publish, wait for the matching command (re-sending), step.

        Returns False, without stepping, when ``stop()`` turns true while waiting.
        """
        fb = self._sample()
        self._send_tick(fb)
        if self.crashed:
            return False
        clock = self._clock
        spin = self.lockstep_spin
        deadline = clock() + self.resend_s
        while True:
            if (stop is not None and stop()) or self.crashed:
                return False
            remaining = deadline - clock()
            if remaining <= 0.0:
                self.resends += 1
                self._send_tick(fb, resend=True)  # same values, new counters
                deadline = clock() + self.resend_s
                continue
            msg = recv_foreign(self.bus, self._own, min(remaining, POLL_S), spin)
            self._now = clock()
            if msg is not None and self.handle_frame(msg):
                self._last_command_at = self._now
                break
        self._advance(self.held)
        return True
