"""`rac resim TRACE --out DIR`: what the controller would have done with a recorded run's samples.

DIR gets the loop's own log (``log.csv``, with the supervisor's state and fault per tick),
``commands.csv`` (each VALVE_CMD recorded beside the re-simulated one), ``resim.json`` (the
comparison and the supervisor's transitions, both runs'), ``commands.png`` and, from the log,
``summary.json`` and the figures (bench/resim.py, docs/interop.md).
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

from bench.cli.common import add_config_arg, add_record_args, parse_latency
from bench.config import GAIN_SETS, load_config
from bench.control_step import CONTROLLERS
from bench.errors import ConfigError
from bench.loop import BUS_LOG_COLUMNS
from bench.records import LiveRun, write_json
from bench.report import report, write_summary
from bench.timing import run_latency
from rac_core.trajectory import TRAJECTORIES


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "resim", help="re-simulate a recorded trace: the commands a controller would have sent",
        description="Feed the feedback frames of a recorded CAN trace (`rac run --trace`, or "
        "python-can's logger) through a controller in virtual time, tick by tick as the "
        "loop saw them, and write its commands beside the recorded ones.")
    p.add_argument("trace", metavar="TRACE", help="the recorded trace (.log, .asc, .blf, ...)")
    p.add_argument("--controller", choices=CONTROLLERS, default="rac",
                   help="the controller to replay through (default rac)")
    p.add_argument("--gains", choices=GAIN_SETS, default="full",
                   help="gain set (default full: `rac run --mode lockstep`'s)")
    p.add_argument("--trajectory", choices=sorted(TRAJECTORIES), default=None,
                   help="reference (default from the config)")
    p.add_argument("--latency", type=parse_latency, default=None, metavar="S|model|tick",
                   help="the lockstep latency the recording ran with (default [timing])")
    add_config_arg(p)
    add_record_args(p, "--out", "runs/resim/")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    p.set_defaults(func=run)


def prepare(args: argparse.Namespace):
    """The config, the trace's existence and the output place, before anything runs."""
    cfg = load_config(args.config)
    trace = Path(args.trace)
    if not trace.is_file():
        raise ConfigError(f"{trace}: no such trace file")
    latency = run_latency(cfg, args.latency)
    return cfg, trace, latency


def run(args: argparse.Namespace) -> int:
    from bench.resim import plot_commands, resimulate, write_commands_csv

    cfg, trace, latency = prepare(args)
    live = LiveRun(args.out, overwrite=args.overwrite, n_ticks=1, n_columns=len(BUS_LOG_COLUMNS),
                   report=True, keep_runs=args.keep_runs, keep_gib=args.keep_gib)
    out = live.start("resim", cfg, getattr(args, "command_line", None),
                     controller=args.controller, gains=args.gains, trace=str(trace))
    with tempfile.TemporaryDirectory(prefix="rac-resim-") as scratch:
        result = resimulate(trace, cfg, out, controller=args.controller, gain_set=args.gains,
                            trajectory=args.trajectory, latency_s=latency,
                            scratch=Path(scratch))
    s = result.summary()
    write_commands_csv(out / "commands.csv", result)
    write_summary(out / "resim.json", s)
    write_json(out / "meta.json", {"truth": dict.fromkeys(("eta", "beta", "b")),
                                   "extra": {"kind": "resim", "mode": "lockstep",
                                             "controller": args.controller,
                                             "gains": args.gains, "trace": str(trace),
                                             "ticks": result.ticks,
                                             "final_state": s["final_state"]}})
    if result.ticks > 1:
        report(out, plots=not args.no_plots)
    if not args.no_plots:
        plot_commands(out / "commands.png", result)
    live.finish(exit_code=0, ticks=result.ticks, final_state=s["final_state"],
                fault=s["fault"])
    same = ("identical to the recorded ones, frame for frame" if s["identical"] else
            "the same values" if s["values_identical"] else
            f"{s['commands_differing']} differ, max |du| {s['max_abs_du_v']:.4g} V, RMS "
            f"{s['rms_du_v']:.4g} V, first at {s['first_difference_t_s']:.3f} s")
    print(f"rac resim: {args.controller} ({args.gains}) on {trace}: {result.ticks} ticks, "
          f"{s['commands_resim']} commands ({s['commands_recorded']} recorded): {same} "
          f"-> {out}")
    print(json.dumps({k: s[k] for k in ("identical", "commands_differing", "max_abs_du_v",
                                        "final_state")}))
    return 0
