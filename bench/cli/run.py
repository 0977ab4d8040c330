"""`rac run`: the 1 kHz controller over CAN, against the bench (can0) or a simulator.

Exit codes (docs/safety.md): 0 the run completed (or stopped safely at its end), 2 an error
before anything moved (config, bus, no feedback), 4 the run ended in FAULT, 5 it ended early
in SAFE (stale feedback, the lockstep simulator gone), 130 SIGINT, 143 SIGTERM. Every way
out sends the safe command with enable off and a final CTRL_STATUS, and closes the log.

``--arm operator`` waits in READY for `rac ctl arm`; `rac ctl stop` and `rac ctl reset` work in
either mode, and the run goes on after a FAULT until its duration ends or a signal comes, so
that the operator can reset and arm again (docs/safety.md, "Operator path").
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import signal
import sys
from pathlib import Path

import rac_native
from bench.cli.common import add_bus_args, add_config_arg, add_cpu_arg, bus_settings
from bench.config import GAIN_SETS, BenchConfig, load_config
from bench.console import print_status
from bench.control_step import CONTROLLERS
from bench.errors import BenchError
from bench.loop import MODES, ControllerNode, LoopOptions
from bench.report import report
from bench.rt import NoGc, describe, set_affinity, setup_realtime
from bench.trace import CanTrace
from canbus.factory import open_bus
from dbc.enums import ControllerState, FaultCode
from rac_core.trajectory import TRAJECTORIES


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="run the controller over CAN (1 kHz, or lockstep)")
    add_bus_args(p)
    add_config_arg(p)
    p.add_argument("--mode", choices=MODES, default="realtime")
    p.add_argument("--controller", choices=CONTROLLERS, default="rac")
    p.add_argument("--gains", choices=GAIN_SETS, default=None,
                   help="gain set (default: 'bench' in real time, 'full' in lockstep)")
    p.add_argument("--trajectory", choices=sorted(TRAJECTORIES), default=None)
    p.add_argument("--duration", type=float, default=10.0, metavar="S",
                   help="how long the loop runs, waiting for an operator ARM included")
    p.add_argument("--arm", choices=ARM_MODES, default=None,
                   help="auto: arm once the feedback is valid; operator: wait in READY for "
                   "`rac ctl arm` (default: [supervisor] auto_arm of the config)")
    p.add_argument("--log", metavar="DIR", default="runs/run", help="log directory")
    p.add_argument("--trace", metavar="FILE", help="raw CAN trace (.log candump, .asc, .blf)")
    p.add_argument("--no-rt", action="store_true",
                   help="skip SCHED_FIFO/mlockall set-up (--cpu still pins)")
    p.add_argument("--rt-priority", type=int, default=80)
    add_cpu_arg(p, "; in lockstep and with --no-rt too, affinity only")
    p.add_argument("--no-report", action="store_true", help="skip figures and summary")
    p.set_defaults(func=run)


EXIT_OK, EXIT_FAULT, EXIT_SAFE, EXIT_SIGINT, EXIT_SIGTERM = 0, 4, 5, 130, 143
ARM_MODES = ("auto", "operator")
_signalled: list[int] = []
_node: list[ControllerNode] = []


def _terminate(signum: int, frame: object) -> None:
    """SIGINT and SIGTERM: safe command, final status, complete log. Only the first signal
    interrupts, and none once the final sequence has started (it must run to its end)."""
    first = not _signalled
    _signalled.append(signum)
    if first and not (_node and _node[0].closing):
        if _node:
            _node[0].stop_message = f"stopped by {signal.Signals(signum).name}"
        raise KeyboardInterrupt


def print_event(line: str) -> None:
    """A supervisor transition or warning, on its own line of stderr."""
    sys.stderr.write(("\n" if sys.stderr.isatty() else "") + "supervisor: " + line + "\n")
    sys.stderr.flush()


def exit_code(node: ControllerNode) -> int:
    """How a run that was not signalled ended: FAULT 4, SAFE on a detection 5, else 0."""
    sup = node.sup
    if sup.state is ControllerState.FAULT:
        return EXIT_FAULT
    if sup.fault not in (FaultCode.NONE, FaultCode.OPERATOR_STOP):
        return EXIT_SAFE
    return EXIT_OK


def with_arm_mode(cfg: BenchConfig, arm: str | None) -> BenchConfig:
    """The config with ``[supervisor] auto_arm`` set by ``--arm`` (None: as configured)."""
    if arm is None:
        return cfg
    sup = dataclasses.replace(cfg.supervisor, auto_arm=arm == "auto")
    return dataclasses.replace(cfg, supervisor=sup)


def run(args: argparse.Namespace) -> int:
    cfg = with_arm_mode(load_config(args.config), args.arm)
    gains = args.gains or ("bench" if args.mode == "realtime" else "full")
    opts = LoopOptions(mode=args.mode, duration_s=args.duration, controller=args.controller,
                       gain_set=gains, trajectory=args.trajectory)
    if args.mode == "realtime" and not args.no_rt:
        print("real-time set-up: " + describe(setup_realtime(args.rt_priority, tuple(args.cpu))),
              file=sys.stderr)
    elif args.cpu:  # lockstep (or --no-rt): the CPUs only, no SCHED_FIFO, no mlockall
        why = "lockstep" if args.mode == "lockstep" else "--no-rt"
        print(f"real-time set-up ({why}: CPU affinity only): " + describe([set_affinity(args.cpu)]),
              file=sys.stderr)
    bus = open_bus(bus_settings(cfg, args))
    trace = CanTrace(args.trace) if args.trace else None
    node = ControllerNode(bus, cfg, opts, args.log, status=print_status,
                          trace=trace.record if trace else None, event=print_event)
    _node[:] = [node]
    _signalled.clear()
    if not cfg.supervisor.auto_arm:
        flags = [f"--{k} {v}" for k, v in (("interface", args.interface),
                                           ("channel", args.channel)) if v]
        ctl = " ".join(["rac ctl arm", *flags])
        print(f"rac run: operator arming: waiting in READY for `{ctl}` (stop, reset likewise)",
              file=sys.stderr)
    old = {sig: signal.signal(sig, _terminate) for sig in (signal.SIGTERM, signal.SIGINT)}
    code = 0
    try:
        with NoGc():
            result = node.run()
        code = exit_code(node)
    except KeyboardInterrupt:
        result = node.result
        code = EXIT_SIGTERM if signal.SIGTERM in _signalled else EXIT_SIGINT
    except BenchError:  # main() prints it and exits 2
        result = node.result
        raise
    finally:
        for sig, handler in old.items():  # the report after the run stays interruptible
            signal.signal(sig, handler)
        with contextlib.suppress(Exception):
            bus.shutdown()
        if trace is not None:
            trace.close()
        write_meta(Path(args.log), cfg, opts, node)
    print(file=sys.stderr)
    if result.reason.startswith("internal error"):
        print(result.reason, file=sys.stderr)
        result.reason = "internal error"
    print(f"{node.sup.state.name} ({node.sup.fault.name}: {node.sup.message or '-'}); "
          f"{result.reason}: {result.ticks} ticks, {result.overruns} overruns, "
          f"{result.stale_ticks} ticks without fresh feedback, rx errors {result.rx_bad or 0}"
          f" -> {args.log}")
    if not args.no_report and result.ticks > 0:
        s = report(Path(args.log))
        print(f"RMS error {s['rms_error_um']:.2f} um, second half "
              f"{s['rms_error_second_half_um']:.2f} um, max |u| {s['max_abs_u']:.2f} V")
    return code


def write_meta(out: Path, cfg, opts: LoopOptions, node: ControllerNode, truth=None) -> None:
    """meta.json for the report: the reference values (nominal data, or the simulated plant's
    true parameters when known) and the run's counters."""
    r = node.result
    ref = truth or cfg.nominal
    meta = {
        "truth": {"eta": ref.eta, "beta": ref.beta, "b": ref.b},
        "extra": {
            "mode": opts.mode, "controller": opts.controller, "gains": opts.gain_set,
            "arm": "auto" if cfg.supervisor.auto_arm else "operator",
            "duration_s": opts.duration_s, "config": cfg.source, "ticks": r.ticks,
            "overruns": r.overruns, "stale_ticks": r.stale_ticks, "rx_ok": r.rx_ok,
            "rx_bad": r.rx_bad, "wall_time_s": r.wall_s, "reason": r.reason,
            "tx_errors": r.tx_errors, "final_state": node.sup.state.name,
            "fault": node.sup.fault.name, "fault_message": node.sup.message,
            "transitions": node.transitions(),
            "real_time_factor": (r.ticks * cfg.loop.dt / r.wall_s) if r.wall_s > 0 else None,
            "build": rac_native.describe(),
        },
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / "meta.json").write_text(json.dumps(meta, indent=2) + "\n", encoding="utf-8")
