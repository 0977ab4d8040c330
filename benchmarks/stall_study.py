"""`rac demo` with stalls, in virtual time (deterministic, not a test).

    .venv/bin/python benchmarks/stall_study.py [--controller arc --plant full --gains bench]

The real loop (``ControllerNode``, realtime mode) and the real simulator node (``SimNode``)
on python-can's `virtual` bus, sharing one virtual clock as in `rac demo`; after the first
second, per tick, the shared loop overruns with probability p_overrun (both miss the tick:
the controller skips it, the simulator sees the gap) or the simulator alone stalls with
probability p_stall (no new sample that tick: a repeated one for the controller); each
overrun or stall lasts 1 to ``longest`` ticks (uniform; a loaded machine stalls in bursts). Frame
stamps and the loop's ``time.time()`` read the virtual clock (as tests/support/vclock.py
does). Second-half RMS error, paper sine, 10 s; by default the RAC on the control model with
its gains.
"""

from __future__ import annotations

import argparse
import random
import tempfile
import time
import types

import can
import can.interfaces.virtual

from bench.config import load_config
from bench.logfile import read_csv
from bench.loop import ControllerNode, LoopOptions
from bench.report import summary
from canbus.clock import VirtualClock
from dbc.codec import Codec
from sim_bus.node import SimNode
from sim_bus.plant import make_plant


def run(p_overrun: float, p_stall: float, seed: int = 1, controller: str = "rac",
        seconds: float = 10.0, longest: int = 1, plant: str = "control",
        gains: str = "control") -> tuple[float, int, int]:
    """(second-half RMS error [um], controller overruns, ticks without a new sample)."""
    clock = VirtualClock()
    wall = types.SimpleNamespace(time=clock, sleep=time.sleep, perf_counter=time.perf_counter,
                                 monotonic=time.monotonic)
    can.interfaces.virtual.time = wall  # frame stamps on the virtual clock
    cfg = load_config()
    channel = f"stall-study-{p_overrun}-{p_stall}-{seed}"
    buses = [can.Bus(interface="virtual", channel=channel, ignore_config=True) for _ in range(2)]
    sim = SimNode(buses[0], make_plant(plant, cfg.plant, seed=0), Codec.load(),
                  mode="realtime", clock=clock, sleep=clock.sleep, spin_s=0.0)
    rng = random.Random(seed)
    armed = [False]  # stalls from the second second on
    stalled = [0]  # simulator ticks still to miss

    def sleep(s: float) -> None:
        clock.sleep(s)
        if armed[0] and p_overrun and rng.random() < p_overrun:
            # the shared loop overran: the next deadline(s) are gone
            clock.advance((rng.randint(1, longest) + rng.random()) * 1e-3)  # and wakes late

    def peer(now: float) -> None:
        if stalled[0] == 0 and armed[0] and p_stall and rng.random() < p_stall:
            stalled[0] = rng.randint(1, longest)
        if stalled[0]:
            stalled[0] -= 1
        else:
            sim.realtime_tick(now)

    opts = LoopOptions(duration_s=seconds, controller=controller, gain_set=gains,
                       sync_to_feedback=False, spin_s=0.0)
    node = ControllerNode(buses[1], cfg, opts, tempfile.mkdtemp(), clock=clock, sleep=sleep,
                          wall=clock, peer=peer)
    tick = node._tick

    def counted_tick(k: int, late: float) -> None:
        armed[0] = k >= 1000
        tick(k, late)

    node._tick = counted_tick  # type: ignore[method-assign]
    try:
        result = node.run()
    finally:
        for bus in buses:
            bus.shutdown()
    rms = summary(read_csv(result.log_path))["rms_error_second_half_um"]
    return rms, result.overruns, result.stale_ticks


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--longest", type=int, nargs="+", default=[1, 5],
                    help="longest stall [ticks] (each 1..longest, uniform)")
    ap.add_argument("--controller", default="rac")
    ap.add_argument("--plant", default="control", choices=("control", "full"))
    ap.add_argument("--gains", default="control")
    args = ap.parse_args()
    kw = {"controller": args.controller, "plant": args.plant, "gains": args.gains}
    print(f"{args.controller} on the {args.plant} plant, gains {args.gains}")
    print("| event | longest [ticks] | 1% | 2% | 5% |")
    print("|---|---|---|---|---|")
    for longest in args.longest:
        for name, which in (("shared-loop overruns", 0), ("simulator stalls", 1)):
            cells = []
            for p in (0.01, 0.02, 0.05):
                probs = (p, 0.0) if which == 0 else (0.0, p)
                cells.append(" / ".join(f"{run(*probs, seed=s, longest=longest, **kw)[0]:.1f}"
                                        for s in args.seeds))
            print(f"| {name} | {longest} | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()
