"""Virtual time for in-process runs on python-can's `virtual` bus, wall clock included.

``bench.rate.VirtualClock`` drives the loop's ticks, but two wall-clock readings remain: the
`virtual` bus stamps every frame with ``time.time()`` and the loop compares that stamp with
its own ``time.time()`` to find the commands in flight (the predictor's horizon). Under load
the gap between the two grows past a tick and the control changes (seen: the RAC chattering
at +-10 V in one run and tracking to 35 um in the next). Pointing both at the virtual clock
makes such a run repeat exactly.
"""

from __future__ import annotations

import time
import types

import can.interfaces.virtual
import pytest

import bench.loop
from bench.rate import VirtualClock


def virtual_wall_clock(monkeypatch: pytest.MonkeyPatch, clock: VirtualClock) -> None:
    """Frame receive stamps and the loop's ``time.time()`` read ``clock`` (test scope)."""
    fake = types.SimpleNamespace(time=clock, sleep=time.sleep, perf_counter=time.perf_counter,
                                 monotonic=time.monotonic)
    monkeypatch.setattr(can.interfaces.virtual, "time", fake)
    monkeypatch.setattr(bench.loop, "time", fake)
