"""Bytecodes a tick executes, per function: the cost figure that does not drift (not a test).

    .venv/bin/python benchmarks/bytecodes.py [--top 25]

Wall-clock medians on this shared machine move by more than most changes from minute to
minute; the number of bytecodes the interpreter runs for one tick does not (each costs about
100-150 machine instructions here, a little under 0.03 us). Counted with ``sys.settrace``
opcode events over 60 ticks after 3000 ticks of warm-up (past the reference's start-up
blend), with the frames handed over in memory and a virtual ``time.time`` (so the
predictor's horizon is the real-time one: 3 commands with the `bench` gains):

- the controller's tick in real time (``ControllerNode``: drain, decode, validate, estimate,
  predict, control, encode, send, status and telemetry, log row);
- the simulator's lockstep tick (``SimNode``: sample, encode and send the feedback, decode
  and verify the command, step the control-model plant), without the command's encode.

On the native build (``rac_native``) the compiled modules run no bytecodes: the count is
then what is still interpreted.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_loop import _MemoryBus

WARM, COUNTED = 3000, 60


class _Tally:
    """Per function: bytecodes run and calls made while tracing."""

    def __init__(self) -> None:
        self.ops: Counter[str] = Counter()
        self.calls: Counter[str] = Counter()

    def trace(self, frame: Any, event: str, arg: Any) -> Callable[..., Any]:
        frame.f_trace_opcodes = True
        code = frame.f_code
        key = f"{Path(code.co_filename).name}:{code.co_name}"
        if event == "call":
            self.calls[key] += 1
        elif event == "opcode":
            self.ops[key] += 1
        return self.trace

    def run(self, step: Callable[[], None]) -> None:
        sys.settrace(self.trace)
        try:
            step()
        finally:
            sys.settrace(None)

    def report(self, label: str, n: int, top: int) -> None:
        print(f"{label}: {sum(self.ops.values()) / n:.0f} bytecodes per tick")
        for key, ops in self.ops.most_common(top):
            print(f"  {ops / n:8.1f}  ({self.calls[key] / n:4.1f} calls)  {key}")


def controller(top: int) -> None:
    from bench.config import load_config
    from bench.loop import ControllerNode, LoopOptions
    from dbc.codec import Codec

    clock = [1.7e9]
    wall = time.time
    time.time = lambda: clock[0]  # the loop's t_now and the frames' stamps: virtual
    try:
        cfg = load_config()
        bus = _MemoryBus()
        codec = Codec.load()
        tally = _Tally()
        with tempfile.TemporaryDirectory() as d:
            node = ControllerNode(bus, cfg, LoopOptions(duration_s=10.0), d)

            def tick(k: int) -> None:
                node._drain()
                node._tick(k, 0.0)

            for k in range(WARM + COUNTED):
                y = 0.01 * math.sin(10e-3 * k)
                for msg in (codec.encode_position(y), codec.encode_pressures(36e5, 34e5, 70e5)):
                    msg.timestamp = clock[0]
                    bus.rx.append(msg)
                clock[0] += 2e-4  # the tick 0.2 ms after the sample
                if k < WARM:
                    tick(k)
                else:
                    tally.run(lambda k=k: tick(k))
                bus.tx.clear()
                clock[0] += 8e-4
            node.writer.close(csv=False)
        bus.shutdown()
    finally:
        time.time = wall
    tally.report("controller tick (real time, bench gains)", COUNTED, top)


def simulator(top: int) -> None:
    from bench.config import load_config
    from dbc.codec import Codec
    from sim_bus.node import SimNode
    from sim_bus.plant import make_plant

    cfg = load_config()
    key = cfg.secoc.key_bytes
    bus = _MemoryBus()
    node = SimNode(bus, make_plant("control", cfg.plant, seed=0), Codec.load(secoc_key=key),
                   mode="lockstep")
    ctl = Codec.load(secoc_key=key)
    bus.rx.append(ctl.encode_secoc_sync())
    tally = _Tally()
    for k in range(WARM + COUNTED):
        u = 2.0 * math.sin(0.01 * k)
        bus.rx.append(ctl.encode_valve_command(u, fb_counter=node.codec.next_counter("POS_FB")))
        if k < WARM:
            node.lockstep_tick()
        else:
            tally.run(node.lockstep_tick)
        bus.tx.clear()
    bus.shutdown()
    tally.report("simulator lockstep tick (control plant)", COUNTED, top)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--top", type=int, default=25, help="functions listed per tick")
    args = ap.parse_args()
    import rac_native

    # compiled modules run no bytecodes: on the native build this counts what is left
    print(f"build: {rac_native.describe()}")
    controller(args.top)
    print()
    simulator(args.top)


if __name__ == "__main__":
    main()
