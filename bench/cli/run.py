"""`rac run`: the 1 kHz controller over CAN, against the bench (can0) or a simulator.

Exit codes (docs/safety.md): 0 the run completed (or stopped safely at its end), 2 an error
before anything moved (arguments, config, the run directory, bus, no feedback), 4 the run
ended in FAULT, 5 it ended early in SAFE (stale feedback, the lockstep simulator gone), 6 its
record could not be written (FAULT LOG_WRITE: disk full), 7 not enough free space for its
record (nothing ran), 130 SIGINT, 143 SIGTERM. Every way out sends the safe command with
enable off and a final CTRL_STATUS, and closes the log. ``--log`` names a new run directory
or a parent for timestamped ones (``bench.records``).

``--arm operator`` waits in READY for `rac ctl arm`; `rac ctl stop` and `rac ctl reset` work in
either mode, and the run goes on after a FAULT until its duration ends or a signal comes, so
that the operator can reset and arm again (docs/safety.md, "Operator path").
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import signal
import sys
from pathlib import Path
from typing import Any

import rac_native
from bench.cli.common import (
    add_bus_args,
    add_config_arg,
    add_cpu_arg,
    add_log_format_arg,
    add_record_args,
    bus_settings,
    check_reference,
    parse_latency,
    rt_priority,
    seconds,
)
from bench.config import GAIN_SETS, BenchConfig, load_config
from bench.console import print_status
from bench.control_step import CONTROLLERS
from bench.errors import BenchError, ConfigError
from bench.excite import Design
from bench.loop import BUS_LOG_COLUMNS, ControllerNode, LoopOptions
from bench.mf4log import apply_log_format, require_for
from bench.records import LiveRun, NoSpaceError, RecordWriteError, check_ticks, write_json
from bench.report import report
from bench.rt import NoGc, describe, set_affinity, setup_realtime
from bench.timing import run_latency
from bench.trace import FORMATS as TRACE_FORMATS
from bench.trace import CanTrace
from canbus.factory import open_bus, resolve
from canbus.modes import MODES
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
    p.add_argument("--duration", type=seconds, default=10.0, metavar="S",
                   help="how long the loop runs, waiting for an operator ARM included")
    p.add_argument("--arm", choices=ARM_MODES, default=None,
                   help="auto: arm once the feedback is valid; operator: wait in READY for "
                   "`rac ctl arm` (default: [supervisor] auto_arm of the config)")
    add_record_args(p, "--log", "runs/run/")
    p.add_argument("--trace", metavar="FILE", help="raw CAN trace (.log candump, .asc, .blf)")
    add_log_format_arg(p)
    p.add_argument("--no-rt", action="store_true",
                   help="skip SCHED_FIFO/mlockall set-up (--cpu still pins)")
    p.add_argument("--rt-priority", type=rt_priority, default=80,
                   help="SCHED_FIFO priority, 1..99 (default 80)")
    add_cpu_arg(p, "; in lockstep and with --no-rt too, affinity only")
    p.add_argument("--no-report", action="store_true", help="skip figures and summary")
    p.add_argument("--latency", type=parse_latency, default=None, metavar="S|model|tick",
                   help="lockstep: when the simulator's valve gets each command (as `rac sim "
                   "--latency`; default: [timing] latency); the predictor counts it in flight")
    p.add_argument("--dither", type=float, default=0.0, metavar="V",
                   help="identification: `rac excite`'s command dither (7 sines, 7-197 Hz, V "
                   "each) added to the controller's command within the valve's range (0: none)")
    p.add_argument("--dither-seed", type=int, default=0, help="the dither's phases")
    p.set_defaults(func=run)


EXIT_OK, EXIT_FAULT, EXIT_SAFE, EXIT_SIGINT, EXIT_SIGTERM = 0, 4, 5, 130, 143
EXIT_LOG_WRITE = RecordWriteError.exit_code  # 6: the run's record could not be written
EXIT_NO_SPACE = NoSpaceError.exit_code  # 7: not enough free space for the record: not armed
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
    """How a run that was not signalled ended: the log lost 6, FAULT 4, SAFE on a detection 5,
    else 0."""
    sup = node.sup
    if sup.fault is FaultCode.LOG_WRITE or node.writer.error is not None:
        return EXIT_LOG_WRITE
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


def prepare(args: argparse.Namespace) -> tuple[BenchConfig, LoopOptions, LiveRun]:
    """Everything checked before the bus opens (nothing runs into an old run, a file or a
    full disk; no bad value is found mid-run): config, options, the run directory."""
    cfg = with_arm_mode(load_config(args.config), args.arm)
    gains = args.gains or ("bench" if args.mode == "realtime" else "full")
    design = Design(dither_v=args.dither, seed=args.dither_seed)
    design.check(cfg.plant.stroke, cfg.plant.valve.u_max)  # its peak within half the valve's
    opts = LoopOptions(mode=args.mode, duration_s=args.duration, controller=args.controller,
                       gain_set=gains, trajectory=args.trajectory,
                       latency_s=run_latency(cfg, args.latency), dither=design.dither())
    check_reference(cfg, opts.trajectory, opts.duration_s)
    n_ticks = check_ticks(opts.duration_s, cfg.loop.dt, len(BUS_LOG_COLUMNS))
    if args.trace:
        check_trace_path(args.trace)
    require_for(args.log_format or cfg.log.format)
    live = LiveRun(args.log, overwrite=args.overwrite, n_ticks=n_ticks,
                   n_columns=len(BUS_LOG_COLUMNS), report=not args.no_report,
                   keep_runs=args.keep_runs, keep_gib=args.keep_gib)
    return cfg, opts, live


def run(args: argparse.Namespace) -> int:
    cfg, opts, live = prepare(args)
    gains = opts.gain_set
    if args.mode == "realtime" and not args.no_rt:
        print("real-time set-up: " + describe(setup_realtime(args.rt_priority, tuple(args.cpu))),
              file=sys.stderr)
    elif args.cpu:  # lockstep (or --no-rt): the CPUs only, no SCHED_FIFO, no mlockall
        why = "lockstep" if args.mode == "lockstep" else "--no-rt"
        print(f"real-time set-up ({why}: CPU affinity only): " + describe([set_affinity(args.cpu)]),
              file=sys.stderr)
    settings = bus_settings(cfg, args)
    bus = open_bus(settings)
    trace = None
    try:  # nothing past here leaves the bus open
        where = resolve(settings)
        trace = open_trace(args.trace) if args.trace else None
        log_dir = live.start("run", cfg, getattr(args, "command_line", None), mode=args.mode,
                             controller=args.controller, gains=gains,
                             trajectory=args.trajectory or cfg.reference.trajectory,
                             duration_s=args.duration, plant=None, seed=None,
                             interface=where.interface, channel=where.channel,
                             bitrate=settings["bitrate"])
        try:
            node = ControllerNode(bus, cfg, opts, log_dir, status=print_status,
                                  trace=trace.record if trace else None, event=print_event)
        except OSError as exc:
            raise RecordWriteError(f"{log_dir}: the log cannot be written: "
                                   f"{exc.strerror or exc}; nothing ran") from exc
    except BaseException:
        if trace is not None:
            trace.close()
        with contextlib.suppress(Exception):
            bus.shutdown()
        raise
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
    error: str | None = None
    try:
        with NoGc():
            result = node.run()
        code = exit_code(node)
    except KeyboardInterrupt:
        result = node.result
        code = EXIT_SIGTERM if signal.SIGTERM in _signalled else EXIT_SIGINT
    except BenchError as exc:
        result, code, error = node.result, getattr(exc, "exit_code", 2), str(exc)
        result.reason = f"error: {exc}"
        raise
    finally:
        for sig, handler in old.items():  # the report after the run stays interruptible
            signal.signal(sig, handler)
        with contextlib.suppress(Exception):
            bus.shutdown()
        trace_extra = None
        if trace is not None:
            trace.close()
            trace_extra = {"trace": str(Path(args.trace).resolve()),
                           "trace_frames": trace.written, "trace_lost": trace.lost,
                           "trace_error": trace.error}
            if (problem := trace.problem()) is not None:
                print(f"rac run: {problem}", file=sys.stderr)
        meta_ok = write_meta(log_dir, cfg, opts, node, extra=trace_extra)
        if error is not None:  # nothing moved: the record says why, there is no report
            live.finish(exit_code=code, error=error, ticks=node.result.ticks)
    print(file=sys.stderr)
    if result.reason.startswith("internal error"):
        print(result.reason, file=sys.stderr)
        result.reason = "internal error"
    print(f"{node.sup.state.name} ({node.sup.fault.name}: {node.sup.message or '-'}); "
          f"{result.reason}: {result.ticks} ticks, {result.overruns} overruns, "
          f"{result.stale_ticks} ticks without fresh feedback, "
          f"{result.samples_moved} samples taken at another instant than their timestamps "
          f"said, rx errors {result.rx_bad or 0} -> {log_dir}")
    if meta_ok and node.writer.error is None:
        apply_log_format(log_dir, args.log_format or cfg.log.format, trace=args.trace)
    return finish_live(live, node, code, meta_ok, report_wanted=not args.no_report)


def finish_live(live: LiveRun, node: ControllerNode, code: int, meta_ok: bool,
                report_wanted: bool, truth: dict[str, float] | None = None) -> int:
    """After a live run: the report (unless the log was lost or not wanted), run.json
    complete, retention; the exit code (EXIT_LOG_WRITE when the record was not written)."""
    log_dir = live.path
    assert log_dir is not None
    writer = node.writer
    lost = writer.error is not None or not meta_ok
    if lost:
        why = writer.error or "meta.json not written"
        print(f"rac: the run's record is incomplete: {why}; {log_dir}/log.bin holds "
              f"{writer.rows_on_disk} of {node.result.ticks} rows (`rac report {log_dir}` "
              "recovers them once there is space)", file=sys.stderr)
        if code not in (EXIT_SIGINT, EXIT_SIGTERM):
            code = EXIT_LOG_WRITE
        return code  # run.json stays incomplete: the record is not whole
    summary: dict[str, Any] | None = None
    if report_wanted and node.result.ticks > 1:
        try:
            summary = report(log_dir)
        except OSError as exc:
            print(f"rac: report not written: {exc.strerror or exc} (`rac report {log_dir}` "
                  "later)", file=sys.stderr)
            return EXIT_LOG_WRITE if code not in (EXIT_SIGINT, EXIT_SIGTERM) else code
        of = ("" if summary.get("position_source") == "y_true"
              else " of the position estimate (a real-time log holds no truth)")
        print(f"RMS error{of} {summary['rms_error_um']:.2f} um, second half "
              f"{summary['rms_error_second_half_um']:.2f} um, max |u| "
              f"{summary['max_abs_u']:.2f} V")
    if not live.finish(exit_code=code, ticks=node.result.ticks,
                       final_state=node.sup.state.name, fault=node.sup.fault.name,
                       fault_message=node.sup.message, overruns=node.result.overruns):
        print(f"rac: {log_dir}/run.json not completed (disk full?)", file=sys.stderr)
        return EXIT_LOG_WRITE if code not in (EXIT_SIGINT, EXIT_SIGTERM) else code
    return code


def open_trace(path: str) -> CanTrace:
    """The --trace file, opened before the run starts; a ConfigError if it cannot be."""
    try:
        return CanTrace(path)
    except (OSError, ValueError) as exc:
        raise ConfigError(f"--trace {path}: cannot be written: {exc}") from exc


def check_trace_path(path: str) -> None:
    """--trace: a format python-can writes, in a place that can be written (before the bus
    opens)."""
    p = Path(path)
    if p.suffix not in TRACE_FORMATS:
        raise ConfigError(f"--trace {path}: the file must end in one of {TRACE_FORMATS}")
    if p.is_dir():
        raise ConfigError(f"--trace {path}: is a directory")


def write_meta(out: Path, cfg, opts: LoopOptions, node: ControllerNode, truth=None,
               extra: dict | None = None) -> bool:
    """meta.json for the report (whole or absent; False if it could not be written): the
    reference values (nominal data, or the simulated plant's true parameters when known), the
    run's counters, and ``extra`` (e.g. what the simulator measured)."""
    r = node.result
    ref = truth or cfg.nominal
    meta = {
        "truth": {"eta": ref.eta, "beta": ref.beta, "b": ref.b},
        "extra": {
            "mode": opts.mode, "controller": opts.controller, "gains": opts.gain_set,
            "arm": "auto" if cfg.supervisor.auto_arm else "operator",
            "duration_s": opts.duration_s, "config": cfg.source, "ticks": r.ticks,
            "overruns": r.overruns, "stale_ticks": r.stale_ticks, "rx_ok": r.rx_ok,
            "samples_moved": r.samples_moved,
            "rx_bad": r.rx_bad, "wall_time_s": r.wall_s, "reason": r.reason,
            "tx_errors": r.tx_errors, "final_state": node.sup.state.name,
            "fault": node.sup.fault.name, "fault_message": node.sup.message,
            "transitions": node.transitions(),
            "real_time_factor": (r.ticks * cfg.loop.dt / r.wall_s) if r.wall_s > 0 else None,
            "build": rac_native.describe(),
            "log_error": node.writer.error,
            "estimate_bounds": node.step.controller.bounds() if node.step is not None else {},
            **({"latency_s": opts.latency_s} if opts.mode == "lockstep" else {}),
            "valve_policy": cfg.timing.valve_policy,  # how the valve takes a command
            **({"dither": [list(d) for d in opts.dither]} if opts.dither else {}),
            **(extra or {}),
        },
    }
    try:
        write_json(out / "meta.json", meta)
    except OSError:
        return False
    return True
