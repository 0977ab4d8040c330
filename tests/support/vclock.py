"""Virtual time for in-process runs on python-can's `virtual` bus, frame stamps included.

``canbus.clock.VirtualClock`` drives the loop's ticks (``clock``, ``sleep``) and its wall clock
(``wall``), but the `virtual` bus stamps every frame with python-can's own ``time.time()``, and
the loop compares that stamp with its wall clock to find the commands in flight (the
predictor's horizon). Under load the gap between the two grows past a tick and the control
changes (seen: the RAC chattering at +-10 V in one run and tracking to 35 um in the next).
Pointing the stamps at the virtual clock too makes such a run repeat exactly.
"""

from __future__ import annotations

import time
import types

import can.interfaces.virtual
import pytest

from canbus.clock import VirtualClock


def virtual_wall_clock(monkeypatch: pytest.MonkeyPatch, clock: VirtualClock) -> None:
    """Frame receive stamps of python-can's `virtual` bus read ``clock`` (test scope); the
    loop takes the same clock as ``wall=clock``."""
    fake = types.SimpleNamespace(time=clock, sleep=time.sleep, perf_counter=time.perf_counter,
                                 monotonic=time.monotonic)
    monkeypatch.setattr(can.interfaces.virtual, "time", fake)
