"""The loop's own timing on the bus: CTRL_TIMING_LATE, _COMPUTE and _FB_AGE, one window each.

Each tick the loop hands its lateness, compute time and feedback age to
:meth:`TickTiming.sample` (three stores into preallocated lists, no allocation). Every DBC
cycle (100 ticks at 1 kHz) the window closes, ``OFFSET`` ticks after CTRL_STATUS's tick: its
ticks' finite values are sorted (once per window, not per tick) into n, min, p50, p99, max
(nearest rank), and the three frames go out on that tick and the two after it, so a tick
encodes at most one of them. Values saturate at the frame's range (``codec.encode``).
"""

from __future__ import annotations

import math

import can

from dbc.codec import Codec

#: (frame, signal prefix) in the order the samples come: lateness, compute, feedback age.
FRAMES = (("CTRL_TIMING_LATE", "late"), ("CTRL_TIMING_COMPUTE", "compute"),
          ("CTRL_TIMING_FB_AGE", "fbage"))
OFFSET = 5  # ticks after CTRL_STATUS's (bench.slow_frames staggers the telemetry at 1..3)


def window_stats(values: list[float]) -> tuple[int, float, float, float, float]:
    """n, min, p50, p99, max of the finite ``values`` (nearest rank); zeros when none."""
    x = [v for v in values if v == v and v not in (math.inf, -math.inf)]
    n = len(x)
    if not n:
        return 0, 0.0, 0.0, 0.0, 0.0
    x.sort()
    return n, x[0], x[math.ceil(0.5 * n) - 1], x[math.ceil(0.99 * n) - 1], x[-1]


class TickTiming:
    """The three timing windows of the loop and their frames (see the module docstring)."""

    __slots__ = ("_age", "_comp", "_late", "_n", "_pending", "_period", "_signals", "codec")

    def __init__(self, codec: Codec, dt: float) -> None:
        self.codec = codec
        self._period = max(1, round(codec.frame(FRAMES[0][0]).cycle_time / dt))
        self._late = [0.0] * self._period
        self._comp = [0.0] * self._period
        self._age = [0.0] * self._period
        self._n = 0  # samples in the open window
        self._pending: list[can.Message] = []  # the closed window's frames not sent yet
        self._signals = tuple(tuple(f"{p}_{s}" for s in ("n", "min", "p50", "p99", "max"))
                              for _, p in FRAMES)

    def sample(self, late_s: float, compute_s: float, fb_age_s: float) -> None:
        """One tick's values (the per-tick call: plain floats into the open window)."""
        i = self._n
        if i < self._period:  # a window holds one period of ticks at most
            self._late[i] = late_s
            self._comp[i] = compute_s
            self._age[i] = fb_age_s
            self._n = i + 1

    def frame(self, k: int) -> can.Message | None:
        """The timing frame due at tick ``k``, if any (the window closes at its first)."""
        if k % self._period == OFFSET % self._period:
            self._pending = self.close()
        return self._pending.pop() if self._pending else None

    def close(self) -> list[can.Message]:
        """The open window's three frames (last first: ``frame`` pops them); a new window."""
        n = self._n
        self._n = 0
        out = []
        for (name, _), signals, buf in zip(FRAMES, self._signals,
                                           (self._late, self._comp, self._age), strict=True):
            stats = window_stats(buf[:n])
            out.append(self.codec.encode(name, dict(zip(signals, stats, strict=True)),
                                         saturate=True))
        out.reverse()
        return out
