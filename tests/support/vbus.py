"""python-can `virtual` buses for the node tests, all shut down after each test (conftest)."""

from __future__ import annotations

from typing import Any

import can

_BUSES: list[can.BusABC] = []


def open_virtual(channel: str, **kwargs: Any) -> can.BusABC:
    """A virtual bus on ``channel``, closed when the test ends."""
    bus = can.Bus(interface="virtual", channel=channel, ignore_config=True, **kwargs)
    _BUSES.append(bus)
    return bus


def close_all() -> None:
    while _BUSES:
        _BUSES.pop().shutdown()
