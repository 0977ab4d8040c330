"""The plant's physics blew up: ``PlantDiverged``, and the check that finds it.

A fixed-step integrator on parameters far outside a real bench's (a near-zero mass, a rigid
oil) runs away within a few ticks: the state goes to inf, then NaN. Each loop that steps a
plant (``bench.offline``, ``sim_bus.node``) checks the state once a tick and stops there, so
what it logged up to that tick is kept and the message says when and what.
"""

from __future__ import annotations

import math

from canbus.errors import BenchError


class PlantDiverged(BenchError):
    """The plant's state is no longer finite (or its physics raised) at ``tick``."""

    exit_code = 8

    def __init__(self, tick: int, t: float, what: str) -> None:
        super().__init__(
            f"the plant's physics diverged at tick {tick} (t {t:.3f} s): {what}; the log "
            "holds every tick before it (parameters far outside a real bench's, e.g. a "
            "near-zero [plant] mass?)")
        self.tick = tick
        self.t = t
        self.partial: object | None = None  # what the run logged up to the tick, if any


def check_finite(tick: int, t: float, **values: float) -> None:
    """Raise ``PlantDiverged`` naming the first value that is not finite."""
    for name, x in values.items():
        if not math.isfinite(x):
            raise PlantDiverged(tick, t, f"{name} = {x}")
