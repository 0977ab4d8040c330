"""`rac sim`: the plant simulator as a CAN node (real time or lockstep), until stopped."""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import signal
import sys
import threading
from collections.abc import Iterator
from typing import Any, TextIO

import rac_native
from bench.cli.common import (
    add_config_arg,
    add_cpu_arg,
    add_plant_arg,
    bus_mapping,
    parse_latency,
    seed_arg,
)
from bench.config import load_config
from bench.errors import ConfigError
from bench.rt import describe, set_affinity
from bench.timing import acting_latency, run_latency
from canbus.factory import open_bus, resolve
from canbus.modes import MODES
from dbc.codec import Codec
from sim_bus.faults import FAULT_NAMES, FaultInjector, FaultSpec, FaultSpecError, parse_fault
from sim_bus.freshness_store import FreshnessStore
from sim_bus.latency import VALVE_POLICIES
from sim_bus.node import SimNode
from sim_bus.plant import make_plant

STATUS_PERIOD_TTY_S = 0.2  # the '\r' status line on a terminal (~5 Hz)
STATUS_PERIOD_LOG_S = 5.0  # one full line every so often when stderr is a file or a pipe
EXIT_CRASHED = 3  # an injected `stop` fault ended the run (the simulator went silent)


def _seconds(minimum: float, strict: bool) -> Any:
    def parse(text: str) -> float:
        value = float(text)
        if not (value > minimum if strict else value >= minimum) or not math.isfinite(value):
            raise argparse.ArgumentTypeError(
                f"must be {'>' if strict else '>='} {minimum:g} s, not {text}")
        return value
    return parse


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "sim",
        help="run the plant simulator as a CAN node (valve and sensors), real time or lockstep",
        description="Stand in for the valve, the cylinder and the sensors on the bus: apply "
        "VALVE_CMD, step the plant, publish POS_FB, PRES_FB, PRES_TANK_FB and SIM_STATUS "
        "(docs/architecture.md, 'The bench on the bus'). Runs until --duration or Ctrl-C.",
    )
    p.add_argument("--interface", help="python-can interface (default: the config's [bus]); "
                   "a different one than the config's drops its channel and options")
    p.add_argument("--channel", help="channel (default: the config's, or the interface's)")
    add_config_arg(p)
    p.add_argument("--mode", choices=MODES, default="realtime",
                   help="realtime: own 1 kHz clock; lockstep: one tick per answered command")
    add_plant_arg(p)
    p.add_argument("--duration", type=_seconds(0.0, True), default=None, metavar="S",
                   help="simulated time to run (default: until Ctrl-C / SIGTERM)")
    p.add_argument("--seed", type=seed_arg, default=0, help="sensor-noise seed")
    p.add_argument("--sensor-delay", type=_seconds(0.0, False), default=0.0, metavar="S",
                   help="feedback reports the measurement this long ago (whole ticks)")
    p.add_argument("--watchdog", type=_seconds(0.0, True), default=0.05, metavar="S",
                   help="realtime: no valid command for this long drives the valve to 0 V")
    p.add_argument("--fault", dest="faults", action="append", type=fault_arg, default=[],
                   metavar="NAME[:KEY=VALUE,...]",
                   help=f"inject a fault (repeatable; docs/faults.md): {', '.join(FAULT_NAMES)}; "
                   "every fault takes at=S and duration=S, e.g. drop:p=0.05 or "
                   "freeze:sensor=position,at=2.0")
    p.add_argument("--latency", type=parse_latency, default=None, metavar="S|model|tick",
                   help="lockstep: each command reaches the valve S after its sample "
                   "('model': the [timing] model's, 'tick': one; default: [timing] latency)")
    p.add_argument("--secoc-state", default=None, metavar="FILE",
                   help="where the valve keeps its SecOC freshness across restarts (default: "
                   "$XDG_STATE_HOME/rac/valve_fv, or ~/.local/state/rac/valve_fv; '' keeps it "
                   "in memory only: a restarted valve then adopts a replayed old session)")
    p.add_argument("--valve-policy", choices=VALVE_POLICIES, default=None,
                   help="the valve takes a command on arrival (real time: the plant integrated "
                   "to its receive time) or at its next cycle, the next sample instant "
                   "(default: [timing] valve_policy)")
    add_cpu_arg(p)
    p.set_defaults(func=run)


def fault_arg(text: str) -> FaultSpec:
    """argparse type of --fault: a FaultSpec, or an error naming the fault or parameter."""
    try:
        return parse_fault(text)
    except FaultSpecError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


@contextlib.contextmanager
def stop_on_signals(stop: threading.Event) -> Iterator[None]:
    """SIGTERM and the first SIGINT set ``stop``; a second Ctrl-C raises KeyboardInterrupt."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: Any) -> None:
        stop.set()
        if signum == signal.SIGINT:
            signal.signal(signal.SIGINT, signal.default_int_handler)

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


@contextlib.contextmanager
def status_printer(node: SimNode, stream: TextIO) -> Iterator[None]:
    """The node's status line on ``stream`` from a side thread, never from the hot path:
    rewritten with '\\r' at ~5 Hz on a terminal, one line every few seconds otherwise."""
    tty = stream.isatty()
    period = STATUS_PERIOD_TTY_S if tty else STATUS_PERIOD_LOG_S
    done = threading.Event()
    width = 0

    def loop() -> None:
        nonlocal width
        while not done.wait(period):
            line = node.status_line()
            if tty:
                stream.write("\r" + line.ljust(width))
                width = len(line)
            else:
                stream.write(line + "\n")
            stream.flush()

    thread = threading.Thread(target=loop, name="rac-sim-status", daemon=True)
    thread.start()
    try:
        yield
    finally:
        done.set()
        thread.join()
        if tty and width:
            stream.write("\n")
            stream.flush()


def run(args: argparse.Namespace) -> int:
    cfg = load_config(args.config)
    if args.cpu:
        print("rac sim: " + describe([set_affinity(args.cpu)]), file=sys.stderr, flush=True)
    try:
        plant = make_plant(args.plant, cfg.plant, seed=args.seed, fmu=cfg.fmu)
    except ValueError as exc:  # FmuError: an FMU that does not fit, named
        raise ConfigError(str(exc)) from exc
    codec = Codec.load(secoc_key=cfg.secoc.key_bytes)
    policy = args.valve_policy or cfg.timing.valve_policy
    latency = (acting_latency(cfg, run_latency(cfg, args.latency), policy)
               if args.mode == "lockstep" else 0.0)
    stop = threading.Event()
    with stop_on_signals(stop):  # from before the banner until the bus is shut down
        mapping = bus_mapping(cfg.bus, args.interface, args.channel)
        bus = open_bus(mapping)
        where = resolve(mapping)
        rogue_bus = None
        try:
            faults = None
            specs = [*cfg.faults, *args.faults]  # the config's [[faults]], then --fault
            if specs:
                if any(f.name in ("rogue", "replay") for f in specs):
                    rogue_bus = open_bus(mapping)  # a second sender: its own handle
                faults = FaultInjector(specs, seed=args.seed, rogue_bus=rogue_bus)
            try:
                store = _fv_store(args.secoc_state) if codec.secured else None
                node = SimNode(bus, plant, codec, mode=args.mode, dt=cfg.loop.dt,
                               fv_store=store,
                               sensor_delay_s=args.sensor_delay, valve_watchdog_s=args.watchdog,
                               lockstep_spin_s=cfg.loop.lockstep_spin_s, faults=faults,
                               latency_s=latency, valve_policy=policy)
            except ValueError as exc:  # FaultSpecError, FreshnessStoreError too
                raise ConfigError(str(exc)) from exc
            if faults is not None:
                print("rac sim: faults " + "; ".join(_describe(f) for f in faults.specs),
                      file=sys.stderr, flush=True)
            print(f"rac sim: {args.plant} plant, {args.mode}, {where.interface} {where.channel}, "
                  f"dt {cfg.loop.dt * 1e3:g} ms, SecOC {'on' if codec.secured else 'off'}, "
                  + (f"command acting {latency * 1e6:.0f} us after its sample, "
                     if args.mode == "lockstep" else f"valve {policy}, ") +
                  f"{rac_native.describe()}; "
                  "Ctrl-C to stop", file=sys.stderr, flush=True)
            with status_printer(node, sys.stderr):
                reason = node.run(duration_s=args.duration, stop_event=stop)
        finally:
            if rogue_bus is not None:
                rogue_bus.shutdown()
            bus.shutdown()
            if plant.KIND == "fmu":  # freed now, not at interpreter exit: pythonfmu's slave
                plant.close()  # freed during finalisation corrupted the heap (native, CI)
    s = node.stats()
    print(f"rac sim: {reason}; {node.status_line()}", file=sys.stderr)
    print(f"rac sim: ticks {s['ticks']}, commands ok {s['commands_ok']}, rejected "
          f"{s['commands_rejected']}, stale {s['commands_stale']}, ignored "
          f"{s['frames_ignored']}, watchdog trips {s['watchdog_trips']}, overruns "
          f"{s['overruns']}, resends {s['resends']}, tx errors {s['tx_errors']}, lockstep spins "
          f"caught {s['spin_hits']} missed {s['spin_misses']}",
          file=sys.stderr)
    if args.mode == "realtime":
        lat = node.latency_stats()
        print(f"rac sim: valve {policy}: command latency from its sample, median arrival "
              f"{lat['latency_arrival_s'] * 1e6:.0f} us, acting "
              f"{lat['latency_applied_s'] * 1e6:.0f} us (p99 "
              f"{lat['latency_applied_p99_s'] * 1e6:.0f} us)", file=sys.stderr)
    if node.faults is not None:
        counts = ", ".join(f"{k} {v}" for k, v in node.faults.stats().items())
        print(f"rac sim: faults: {counts}", file=sys.stderr)
    if node.diverged is not None:
        print(f"rac sim: error: {node.diverged}", file=sys.stderr)
        return node.diverged.exit_code
    return EXIT_CRASHED if reason == "crashed" else 0


def _fv_store(arg: str | None) -> FreshnessStore | None:
    """The valve's freshness store: ``--secoc-state``, or the default place ('' : none)."""
    if arg == "":
        return None
    if arg is None:
        base = os.environ.get("XDG_STATE_HOME") or os.path.expanduser("~/.local/state")
        arg = os.path.join(base, "rac", "valve_fv")
    return FreshnessStore(arg)


def _describe(f: FaultSpec) -> str:
    params = ",".join(f"{k}=0x{v:03X}" if k == "id" else f"{k}={v}" for k, v in f.params.items())
    end = "" if math.isinf(f.duration) else f" for {f.duration:g} s"
    return f"{f.name}({params}) at {f.at:g} s{end}"
