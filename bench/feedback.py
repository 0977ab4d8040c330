"""The feedback the controller node holds between ticks: its newest valid sample, named.

The loop updates one ``Feedback`` in place as frames come in (``POS_FB``, ``PRES_FB``,
``PRES_TANK_FB``; signal names as in the DBC) and hands it to the supervisor each tick.
Times: ``t_pos``/``t_pres`` on the loop's clock, ``pos_stamp`` the frame's receive timestamp
(the loop's ``wall`` base).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(slots=True)
class Feedback:
    """The newest valid sample and whether it came since the last tick; SI units."""

    y: float = math.nan  # POS_FB.position [m]
    p1: float = math.nan  # PRES_FB.p1, p2: chamber pressures [Pa]
    p2: float = math.nan
    ps: float = math.nan  # PRES_FB.ps: supply pressure [Pa]
    pt: float = math.nan  # PRES_TANK_FB.pt: tank pressure [Pa] (a slow frame)
    pos_counter: int = 0  # POS_FB's alive counter (the lockstep simulator's match key)
    t_pos: float = -math.inf  # arrival of the newest valid POS_FB [s]
    t_pres: float = -math.inf  # arrival of the newest valid PRES_FB [s]
    pos_stamp: float = math.nan  # receive timestamp of the newest valid POS_FB [s]
    new_pos: bool = False  # a new valid POS_FB came since the last tick
    new_pres: bool = False  # a new valid PRES_FB came since the last tick

    @property
    def pressures(self) -> tuple[float, float, float, float]:
        """(p1, p2, ps, pt), as the control step takes them."""
        return self.p1, self.p2, self.ps, self.pt
