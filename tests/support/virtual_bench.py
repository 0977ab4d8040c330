"""The controller and the simulator node in one process and virtual time on python-can's
`virtual` bus: the set-up the loop's integration tests share.

``virtual_bench`` opens the channel (a fresh name per test), puts the frames' receive stamps
on the virtual clock (``tests.support.vclock``), starts the simulator node in real-time mode on
that clock, and closes every bus it opened at the end, whatever the test did.
"""

from __future__ import annotations

import uuid
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import pytest

from bench.config import BenchConfig
from bench.loop import ControllerNode, LoopOptions
from canbus.clock import VirtualClock
from dbc.codec import Codec
from dbc.receiver import Decoded
from sim_bus.faults import FaultInjector
from sim_bus.node import SimNode
from sim_bus.plant import make_plant
from tests.support.vclock import virtual_wall_clock


@dataclass
class VirtualBench:
    """One channel, its clock and its simulator node; ``buses`` are closed at the end."""

    channel: str
    clock: VirtualClock
    sim: SimNode
    buses: list[can.BusABC] = field(default_factory=list)

    def bus(self, **kwargs: Any) -> can.BusABC:
        """Another node's bus on the channel (a controller's, a monitor's, a rogue's)."""
        bus = can.Bus(interface="virtual", channel=self.channel, ignore_config=True, **kwargs)
        self.buses.append(bus)
        return bus

    def controller(self, cfg: BenchConfig, opts: LoopOptions, run_dir: Path,
                   bus: can.BusABC | None = None, **kwargs: Any) -> ControllerNode:
        """A controller node on the bench's clock (ticks, sleeps and wall clock alike), the
        simulator ticking as its peer unless ``peer`` is given; its events dropped unless
        ``event`` is."""
        kwargs.setdefault("peer", self.sim.realtime_tick)
        kwargs.setdefault("event", lambda line: None)
        c = self.clock
        return ControllerNode(bus or self.bus(), cfg, opts, run_dir, clock=c, sleep=c.sleep,
                              wall=c, **kwargs)


def received(bus: can.BusABC) -> list[Decoded]:
    """Every frame waiting on ``bus``, decoded by a fresh receiver."""
    rx = Codec.load().receiver()
    return [rx.decode(m) for m in iter(lambda: bus.recv(0.0), None)]


def run_options(duration_s: float, controller: str = "rac", gain_set: str = "control",
                **kwargs: Any) -> LoopOptions:
    """The loop's options for a virtual-time run: not locked to the feedback, no spinning."""
    return LoopOptions(duration_s=duration_s, controller=controller, gain_set=gain_set,
                       sync_to_feedback=False, spin_s=0.0, **kwargs)


@contextmanager
def virtual_bench(monkeypatch: pytest.MonkeyPatch, cfg: BenchConfig, *, plant: str = "control",
                  tag: str = "test", sign: bool = True, faults: Sequence[str] | None = None,
                  **sim_kwargs: Any) -> Iterator[VirtualBench]:
    """The bench on a fresh channel: the simulator node (``plant``, seed 0, real-time mode,
    signing its feedback with ``cfg``'s key as `rac sim` does unless ``sign`` is False) on a
    virtual clock; with ``faults`` (``sim_bus.faults`` specs, maybe none) between the node
    and its bus a fault injector, seed 0, its rogue frames on a bus of their own (None: no
    injector); ``sim_kwargs`` go to ``SimNode``."""
    # a .blf trace stores the channel's trailing number as 16 bits: end it in letters
    channel = f"{tag}-{uuid.uuid4().hex[:8]}-vbus"
    clock = VirtualClock()
    virtual_wall_clock(monkeypatch, clock)
    bench = VirtualBench(channel, clock, None)  # type: ignore[arg-type]  # sim set below
    try:
        sim_bus = bench.bus()
        injector = (FaultInjector(list(faults), seed=0, rogue_bus=bench.bus())
                    if faults is not None else None)
        codec = Codec.load(secoc_key=cfg.secoc.key_bytes if sign else None)
        bench.sim = SimNode(sim_bus, make_plant(plant, cfg.plant, seed=0), codec,
                            mode="realtime", clock=clock, sleep=clock.sleep, spin_s=0.0,
                            faults=injector, **sim_kwargs)
        yield bench
    finally:
        for b in bench.buses:
            b.shutdown()
