"""`rac demo`: simulator and controller together on python-can's in-process `virtual` bus.

No root, no vcan0, no hardware. Two nodes, each with its own Bus object on one virtual
channel, exchange every frame through the bus and the codec (E2E checks included). They
share one interpreter, so they also share one 1 kHz clock: the controller's loop runs the
simulator node's real-time tick at the start of each of its ticks (as two threads, the GIL
made both late by up to milliseconds, and the RAC does not survive commands that miss their
tick). A command therefore acts one tick after its sample, as over a real bus. Then the
report (summary and figures) is written to DIR.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
from pathlib import Path

import rac_native
from bench.cli.common import add_config_arg
from bench.config import load_config
from bench.console import print_status
from bench.control_step import CONTROLLERS
from bench.loop import ControllerNode, LoopOptions
from bench.report import report
from bench.rt import NoGc
from canbus.factory import open_bus
from dbc.codec import Codec
from sim_bus.node import SimNode
from sim_bus.plant import PLANT_KINDS, make_plant


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help="the paper's experiment in real time: simulator + controller on a virtual bus",
    )
    p.add_argument("--duration", type=float, default=10.0, metavar="S")
    p.add_argument("--out", metavar="DIR", default="runs/demo")
    p.add_argument("--plant", choices=PLANT_KINDS, default="control",
                   help="simulated plant (default: the paper's control model)")
    p.add_argument("--controller", choices=CONTROLLERS, default="rac")
    p.add_argument("--seed", type=int, default=0)
    add_config_arg(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    cfg = load_config(args.config)
    channel = f"rac-demo-{os.getpid()}"
    bus_cfg = {"interface": "virtual", "channel": channel, "bitrate": cfg.bus.bitrate}
    codec = Codec.load(secoc_key=cfg.secoc.key_bytes)
    sim_bus = open_bus(bus_cfg)
    ctl_bus = open_bus(bus_cfg)
    plant = make_plant(args.plant, cfg.plant, seed=args.seed)
    sim = SimNode(sim_bus, plant, codec, mode="realtime", dt=cfg.loop.dt)
    opts = LoopOptions(mode="realtime", duration_s=args.duration, controller=args.controller,
                       gain_set="control" if args.plant == "control" else "bench",
                       sync_to_feedback=False)  # one clock: nothing to lock to
    out = Path(args.out)
    node = ControllerNode(ctl_bus, cfg, opts, out,  # its own codec: its own counters, FV
                          status=lambda line: _status(line, sim), peer=sim.realtime_tick)
    print(f"demo: {args.controller} on the {args.plant} model, {args.duration:g} s in real time"
          f" on the virtual bus {channel!r}; {rac_native.describe()}", file=sys.stderr)
    try:
        with NoGc():
            result = node.run()
    finally:
        for bus in (sim_bus, ctl_bus):
            with contextlib.suppress(Exception):
                bus.shutdown()
    sys.stderr.write("\n")
    from bench.cli.run import write_meta  # the same meta.json as `rac run`

    write_meta(out, cfg, opts, node, truth=cfg.plant)
    s = report(out)
    print(
        f"{result.ticks} ticks, {result.overruns} overruns, {result.stale_ticks} stale; "
        f"RMS error {s['rms_error_um']:.2f} um, second half {s['rms_error_second_half_um']:.2f}"
        f" um, max |u| {s['max_abs_u']:.2f} V; figures and summary in {out}/"
    )
    return 0


def _status(line: str, sim: SimNode) -> None:
    print_status(f"{line} | sim {sim.status_line()}")
