"""Which command acts over which part of a tick: a command acting a latency after its sample.

The paper's sampled loop applies the command u_k over [t_k, t_k+1) (latency 0). On the bench
u_k reaches the valve L after the sample t_k, so over [t_k, t_k+1) the command of the sample
W = floor(L/dt) ticks before acts up to t_k + (L - W*dt), the next one from there on: the
plant's step is split at that instant (``step_split``), each piece with the plant's own
sub-step rule (``ceil(piece / (1 ms / substeps))`` equal RK4 sub-steps). Offline and the
lockstep simulator both step through ``DelayedCommand``, so they stay bit-identical at any
latency; at latency 0 it is exactly ``plant.step(u, dt)``.

``valve_policy`` says when the valve takes a command that has arrived: ``on-arrival`` at once
(an event-driven amplifier), ``next-cycle`` at its next cycle, taken here as synchronous with
the sample instants (CANopen SYNC): the arrival latency rounded up to whole ticks
(``applied_latency``).
"""

from __future__ import annotations

import math
from collections import deque
from typing import Literal

from sim_bus.plant import Plant

ValvePolicy = Literal["on-arrival", "next-cycle"]
VALVE_POLICIES: tuple[ValvePolicy, ...] = ("on-arrival", "next-cycle")
MAX_LATENCY_TICKS = 10  # a command older than this never acts usefully: refuse it


def applied_latency(arrival_s: float, policy: str, dt: float) -> float:
    """Sample-to-acting time [s] of a command that reaches the valve ``arrival_s`` after its
    sample: itself (``on-arrival``), or rounded up to the next sample instant (``next-cycle``)."""
    if policy not in VALVE_POLICIES:
        raise ValueError(f"valve policy must be one of {VALVE_POLICIES}, not {policy!r}")
    if not 0.0 <= arrival_s <= MAX_LATENCY_TICKS * dt:
        raise ValueError(f"latency must be within 0..{MAX_LATENCY_TICKS} ticks, not {arrival_s}")
    if policy == "on-arrival":
        return arrival_s
    return math.ceil(arrival_s / dt - 1e-9) * dt


def step_split(plant: Plant, u_before: float, u_after: float, at: float, dt: float) -> None:
    """Advance ``plant`` by dt with ``u_before`` up to ``at`` [s into the step], ``u_after`` on.

    ``0 < at < dt``; the plant's clock ends at exactly its start + dt.
    """
    t0 = plant.t
    plant.step(u_before, at)
    plant.step(u_after, dt - at)
    plant.t = t0 + dt


class DelayedCommand:
    """Steps a plant one tick at a time, each command acting ``latency_s`` after its sample.

    ``step(plant, u)``: u is the command computed from this tick's sample; the plant advances
    over the tick with the commands acting in it. Before the first command acts, ``u0`` (0 V:
    the valve at rest) does.
    """

    def __init__(self, latency_s: float, dt: float, u0: float = 0.0) -> None:
        if not dt > 0.0:
            raise ValueError(f"dt must be > 0, not {dt}")
        if not 0.0 <= latency_s <= MAX_LATENCY_TICKS * dt:
            raise ValueError(f"latency must be within 0..{MAX_LATENCY_TICKS} ticks, "
                             f"not {latency_s} s")
        whole = math.floor(latency_s / dt + 1e-9)
        at = latency_s - whole * dt
        self.latency_s = latency_s
        self.dt = dt
        self.at = at if at > 1e-12 * dt else 0.0  # where in the tick the command changes
        self._waiting: deque[float] = deque([u0] * whole)  # computed, not acting yet
        self.acting = u0

    def step(self, plant: Plant, u: float) -> None:
        """Advance ``plant`` one tick; u comes from the sample at the start of this tick."""
        if self.latency_s == 0.0:
            self.acting = u
            plant.step(u, self.dt)
            return
        self._waiting.append(u)
        new = self._waiting.popleft()  # the command of the sample W ticks ago
        if self.at == 0.0:
            plant.step(new, self.dt)
        else:
            step_split(plant, self.acting, new, self.at, self.dt)
        self.acting = new
