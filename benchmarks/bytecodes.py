"""Bytecodes a tick executes, per function: the cost figure that does not drift (not a test).

    .venv/bin/python benchmarks/bytecodes.py [--top 25] [--feedback on|off]

Wall-clock medians on this shared machine move by more than most changes from minute to
minute; the number of bytecodes the interpreter runs for one tick does not. Counted with
``sys.settrace`` opcode events over 200 ticks (two cycles of the 100 ms frames) after 3000 of
warm-up (past the reference's start-up blend), with the frames handed over in memory (signed
as the simulator signs them, as ``bench_loop.py tick`` does; ``--feedback off``: not) and a
virtual clock for the loop's ``clock`` and ``wall`` (the predictor's horizon the real-time one):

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
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_loop import _MemoryBus, _Sensors, tick_config

from dbc.enums import ControllerState

WARM, COUNTED = 3000, 200  # two whole cycles of the 100 ms frames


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


def controller(top: int, auth: bool) -> None:
    from bench.loop import ControllerNode, LoopOptions

    clock = [1.7e9]

    def now() -> float:  # the loop's clock, its t_now and the frames' stamps: virtual
        return clock[0]

    cfg = tick_config(auth)
    bus = _MemoryBus()
    sensors = _Sensors(cfg, auth)
    tally = _Tally()
    with tempfile.TemporaryDirectory() as d:
        node = ControllerNode(bus, cfg, LoopOptions(duration_s=10.0), d, clock=now, wall=now)
        if sensors.signer is not None:  # the session the sensor signs for, as at a run's start
            node._sync()

        def tick(k: int) -> None:
            node._drain()
            node._tick(k, 0.0)

        for k in range(WARM + COUNTED):
            for sent in bus.tx:  # what the controller sent: its session
                sensors.heard(sent)
            bus.tx.clear()
            for msg in sensors.frames(k):
                msg.timestamp = clock[0]
                bus.rx.append(msg)
            clock[0] += 2e-4  # the tick 0.2 ms after the sample
            if k < WARM:
                tick(k)
            else:
                tally.run(lambda k=k: tick(k))
            clock[0] += 8e-4
        if node.state is not ControllerState.RUNNING or node.intake.auth_errors:
            raise RuntimeError(f"the loop did not control: {node.state.name}, "
                               f"{node.intake.auth_errors} feedback frames did not verify")
        node.writer.close(csv=False)
    bus.shutdown()
    what = "authenticated" if auth else "unauthenticated"
    tally.report(f"controller tick (real time, bench gains, feedback {what})", COUNTED, top)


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
    ap.add_argument("--feedback", choices=("on", "off"), default="on",
                    help="the feedback authenticated ([secoc] feedback) or not")
    args = ap.parse_args()
    import rac_native

    # compiled modules run no bytecodes: on the native build this counts what is left
    print(f"build: {rac_native.describe()}")
    controller(args.top, args.feedback == "on")
    print()
    simulator(args.top)


if __name__ == "__main__":
    main()
