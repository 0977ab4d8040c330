"""The loop's own timing on the bus: CTRL_TIMING_LATE, _COMPUTE and _FB_AGE, one window each.

Each tick the loop hands its lateness, compute time and feedback age to
:meth:`TickTiming.sample` (three stores into preallocated lists, no allocation). Every DBC
cycle (100 ticks at 1 kHz) the window closes, ``OFFSET`` ticks after CTRL_STATUS's tick (its
values copied), and its three frames go out on that tick and the two after it: each of those
ticks sorts one quantity's finite values (once per window, not per tick) into n, min, p50, p99,
max (nearest rank) and encodes its frame. Values saturate at the frame's range
(``codec.encode``).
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
    x = list(filter(math.isfinite, values))
    n = len(x)
    if not n:
        return 0, 0.0, 0.0, 0.0, 0.0
    x.sort()
    return n, x[0], x[math.ceil(0.5 * n) - 1], x[math.ceil(0.99 * n) - 1], x[-1]


class TickTiming:
    """The three timing windows of the loop and their frames (see the module docstring)."""

    __slots__ = ("_age", "_comp", "_late", "_n", "_period", "_signals", "codec", "pending")

    def __init__(self, codec: Codec, dt: float) -> None:
        self.codec = codec
        self._period = max(1, round(codec.frame(FRAMES[0][0]).cycle_time / dt))
        self._late = [0.0] * self._period
        self._comp = [0.0] * self._period
        self._age = [0.0] * self._period
        self._n = 0  # samples in the open window
        self._signals = tuple(tuple(f"{prefix}_{s}" for s in ("n", "min", "p50", "p99", "max"))
                              for _, prefix in FRAMES)
        # the closed window's values not sent yet: (frame, its signals, the values), last first
        self.pending: list[tuple[str, tuple[str, ...], list[float]]] = []

    def sample(self, late_s: float, compute_s: float, fb_age_s: float) -> None:
        """One tick's values (the per-tick call: plain floats into the open window)."""
        i = self._n
        if i < self._period:  # a window holds one period of ticks at most
            self._late[i] = late_s
            self._comp[i] = compute_s
            self._age[i] = fb_age_s
            self._n = i + 1

    def phases(self) -> tuple[tuple[int, int], ...]:
        """(period, phase) in ticks of the ticks that send a frame (the window's close, the
        two after); a frame not sent on its tick stays ``pending``."""
        return tuple((self._period, (OFFSET + i) % self._period) for i in range(len(FRAMES)))

    def frame(self, k: int) -> can.Message | None:
        """The timing frame due at tick ``k``, if any: the window closes at the first of the
        three ticks; each computes and encodes one frame."""
        if k % self._period == OFFSET % self._period:
            self.close()
        if not self.pending:
            return None
        name, signals, values = self.pending.pop()
        return self.codec.encode(name, dict(zip(signals, window_stats(values), strict=True)),
                                 saturate=True)

    def close(self) -> None:
        """The open window's values (copied) for the next three frames; a new window."""
        n = self._n
        self._n = 0
        sig = self._signals
        self.pending = [(FRAMES[2][0], sig[2], self._age[:n]),
                         (FRAMES[1][0], sig[1], self._comp[:n]),
                         (FRAMES[0][0], sig[0], self._late[:n])]
