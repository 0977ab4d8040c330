"""How both nodes run on the bus: in real time on their own clocks, or in lockstep (the
simulator waits for each tick's command; docs/architecture.md "The bench on the bus")."""

from __future__ import annotations

from typing import Literal

Mode = Literal["realtime", "lockstep"]
MODES: tuple[Mode, ...] = ("realtime", "lockstep")
