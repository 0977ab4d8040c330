"""`rac demo`: simulator and controller together on python-can's in-process `virtual` bus.

No root, no vcan0, no hardware. Two nodes, each with its own Bus object on one virtual
channel, exchange every frame through the bus and the codec (E2E checks included). They
share one interpreter, so they also share one 1 kHz clock: the controller's loop runs the
simulator node's real-time tick at the start of each of its ticks (as two threads, the GIL
made both late by up to milliseconds, and the RAC does not survive commands that miss their
tick). The simulator's valve takes a command as ``[timing] valve_policy`` says: on arrival
(the plant integrated to the frame's receive time, then on with it) or at its next tick; the
latency it measured from each sample to its command goes to meta.json and the summary. Then
the report (summary and figures) is written to DIR.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
from array import array
from pathlib import Path

import rac_native
from bench.cli.common import (
    add_config_arg,
    add_record_args,
    check_reference,
    rt_priority,
    seconds,
    seed_arg,
)
from bench.config import BenchConfig, load_config
from bench.console import print_status
from bench.control_step import CONTROLLERS
from bench.errors import BenchError
from bench.loop import BUS_LOG_COLUMNS, ControllerNode, LoopOptions
from bench.records import LiveRun, check_ticks
from bench.report import position_error_um, read_run_log
from bench.rt import NoGc, describe, setup_realtime
from canbus.factory import open_bus
from dbc.codec import Codec
from sim_bus.node import SimNode
from sim_bus.plant import PLANT_KINDS, make_plant


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help="closed loop in real time: simulator + controller on a virtual bus",
    )
    p.add_argument("--duration", type=seconds, default=10.0, metavar="S")
    add_record_args(p, "--out", "runs/demo/")
    p.add_argument("--plant", choices=PLANT_KINDS, default="full",
                   help="simulated plant (default: the full model, the bench's stand-in; "
                   "--plant control --controller rac is the paper's experiment)")
    p.add_argument("--controller", choices=CONTROLLERS, default="arc")
    p.add_argument("--seed", type=seed_arg, default=0)
    p.add_argument("--panel", action="store_true",
                   help="the bench panel in the browser, fed from the loop's log off the tick "
                   "path (docs/panel.md; needs the panel extra)")
    p.add_argument("--panel-port", type=int, default=8350, metavar="N",
                   help="the panel's port on 127.0.0.1 (default 8350; 0: any free port)")
    p.add_argument("--rt-priority", type=rt_priority, default=None, metavar="N",
                   help="run the demo's loop at SCHED_FIFO priority N (root or an rtprio "
                   "limit; default: not): with --panel on a small machine it keeps the loop's "
                   "timing while a browser draws (docs/panel.md)")
    add_config_arg(p)
    p.set_defaults(func=run)


def prepare(args: argparse.Namespace) -> tuple[BenchConfig, LiveRun]:
    """Everything checked before the run starts: the config, the reference, the directory."""
    cfg = load_config(args.config)
    if not 0 <= args.panel_port <= 65535:
        raise BenchError(f"--panel-port {args.panel_port}: must be 0..65535")
    check_reference(cfg, None, args.duration)
    n_ticks = check_ticks(args.duration, cfg.loop.dt, len(BUS_LOG_COLUMNS))
    live = LiveRun(args.out, overwrite=args.overwrite, n_ticks=n_ticks,
                   n_columns=len(BUS_LOG_COLUMNS), report=True, keep_runs=args.keep_runs,
                   keep_gib=args.keep_gib)
    return cfg, live


def run(args: argparse.Namespace) -> int:
    cfg, live = prepare(args)
    channel = f"rac-demo-{os.getpid()}"
    bus_cfg = {"interface": "virtual", "channel": channel, "bitrate": cfg.bus.bitrate}
    codec = Codec.load(secoc_key=cfg.secoc.key_bytes)
    sim_bus = open_bus(bus_cfg)
    ctl_bus = open_bus(bus_cfg)
    plant = make_plant(args.plant, cfg.plant, seed=args.seed)
    sim = SimNode(sim_bus, plant, codec, mode="realtime", dt=cfg.loop.dt,
                  valve_policy=cfg.timing.valve_policy)
    opts = LoopOptions(mode="realtime", duration_s=args.duration, controller=args.controller,
                       gain_set="control" if args.plant == "control" else "bench",
                       sync_to_feedback=False)  # one clock: nothing to lock to
    out = live.start("demo", cfg, getattr(args, "command_line", None), mode="realtime",
                     controller=args.controller, gains=opts.gain_set, plant=args.plant,
                     seed=args.seed,
                     duration_s=args.duration, interface="virtual", channel=channel,
                     trajectory=cfg.reference.trajectory)
    node = ControllerNode(ctl_bus, cfg, opts, out,  # its own codec: its own counters, FV
                          status=lambda line: _status(line, sim), peer=sim.realtime_tick)
    panel = None
    if args.panel:
        from bench.panel import free_port, require
        from bench.panel.launch import DemoPanel

        require()
        panel = DemoPanel(node, bus_cfg, args.panel_port or free_port())
        if args.rt_priority is None and (os.cpu_count() or 1) <= 4:
            print(f"panel: a browser on this {os.cpu_count()}-CPU machine takes CPU from the "
                  "loop (docs/panel.md): --rt-priority 80 keeps its timing (SCHED_FIFO), or "
                  "open the page from another machine", file=sys.stderr)
    if args.rt_priority is not None:  # after the panel's start: its process is not real time
        print("real-time set-up: " + describe(setup_realtime(args.rt_priority,
                                                             lock_memory=False)),
              file=sys.stderr)
    print(f"demo: {args.controller} on the {args.plant} model, {args.duration:g} s in real time"
          f" on the virtual bus {channel!r}; {rac_native.describe()}", file=sys.stderr)
    sim.truth_trace = array("d")  # the simulator's true position per sample
    try:
        with NoGc():
            result = node.run()
    finally:
        if panel is not None:
            panel.close()
        for bus in (sim_bus, ctl_bus):
            with contextlib.suppress(Exception):
                bus.shutdown()
    sys.stderr.write("\n")
    from bench.cli.run import exit_code, finish_live, write_meta  # as `rac run` does

    lat = sim.latency_stats()
    true = _true_error(out, sim)
    meta_ok = write_meta(out, cfg, opts, node, truth=cfg.plant,
                         extra={"plant": args.plant, "valve_policy": sim.valve_policy, **lat,
                                **true})
    print(f"{result.ticks} ticks, {result.overruns} overruns, {result.stale_ticks} stale; "
          f"{node.sup.state.name} ({node.sup.fault.name}); valve {sim.valve_policy}: commands "
          f"at the valve {lat['latency_arrival_s'] * 1e6:.0f} us after their sample, acting "
          f"{lat['latency_applied_s'] * 1e6:.0f} us (medians; p99 "
          f"{lat['latency_applied_p99_s'] * 1e6:.0f}) -> {out}/")
    code = finish_live(live, node, exit_code(node), meta_ok, report_wanted=True)
    if true:
        print(f"true error (the simulator's position, as `rac simulate` reports it): RMS "
              f"{true['true_rms_error_um']:.2f} um, second half "
              f"{true['true_rms_error_second_half_um']:.2f} um")
    return code


def _true_error(out: Path, sim: SimNode) -> dict[str, float]:
    """The true tracking error of the run in ``out``: its log's y_d against the position
    the simulator had at each logged tick; {} when there is no log to pair it with.

    The loop runs the simulator's tick (one sample each) just before each of its own, and
    logs a row for every tick it runs, so the log's rows are the last samples'
    (``SimNode.truth_trace``; the ones before are from waiting for the first feedback)."""
    trace = sim.truth_trace if sim.truth_trace is not None else array("d")
    try:
        log, _ = read_run_log(out)
    except (OSError, ValueError):
        return {}
    if len(log) == 0 or len(trace) < len(log):
        return {}
    whole, second_half = position_error_um(log["t"], log["y_d"], trace[len(trace) - len(log):])
    return {"true_rms_error_um": whole, "true_rms_error_second_half_um": second_half}


def _status(line: str, sim: SimNode) -> None:
    print_status(f"{line} | sim {sim.status_line()}")
