"""Phase lock: nudge the controller's tick grid to a fixed offset after the sensor's frames.

Ticks that fall ``sync_offset_s`` after the POS_FB frames arrive (their receive timestamps)
make a command reach the valve before its next sample instant: a fixed one-tick transport
delay, which the predictor expects (``bench.loop.LoopOptions``: sync_*).
"""

from __future__ import annotations

import math


def phase_step(age: float, dt: float, offset_s: float, gain: float,
               max_step_s: float) -> float | None:
    """How far to shift the tick grid [s] when the newest POS_FB is ``age`` old at the tick;
    None when there is no recent frame to lock to."""
    if not 0.0 <= age < 2.0 * dt:
        return None
    # > 0: we tick too long after the sample; wrapped, since just before a sample is
    # also just after the previous one
    err = (age - offset_s + 0.5 * dt) % dt - 0.5 * dt
    step = -gain * err
    return max(-max_step_s, min(max_step_s, step))


def sample_offset(age: float, since: float, dt: float, offset_s: float) -> int:
    """Sample periods between the newest POS_FB and the tick's own sample (locked, that one
    arrives ``offset_s`` before the tick's grid instant): 1 when a tick that woke late found
    the next sample in already, -1 when the one in is a period older (it came late, or the
    loop skipped ticks). ``age``: the frame's age, ``since``: the time since the tick's grid
    instant, both now [s]."""
    if not math.isfinite(age):
        return 0
    return round((since - age + offset_s) / dt)
