"""The clocks a node runs on: the system's by default, a virtual one in tests.

A node takes ``clock() -> s`` (monotonic: deadlines, waits), ``sleep(s)`` and, where frames'
receive timestamps are compared, ``wall() -> s`` (their base, ``time.time``) as arguments; a
test passes one ``VirtualClock`` for all three and the run repeats exactly.
"""

from __future__ import annotations


class VirtualClock:
    """A clock that only moves when told to: sleep() advances it. For deterministic tests."""

    def __init__(self, t0: float = 0.0) -> None:
        self.t = t0

    def __call__(self) -> float:
        return self.t

    def sleep(self, seconds: float) -> None:
        if seconds > 0.0:
            self.t += seconds

    def advance(self, seconds: float) -> None:
        self.t += seconds
