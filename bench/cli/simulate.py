"""`rac simulate`: the paper's experiment offline, in virtual time, with the report."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from bench.cli.common import (
    add_log_format_arg,
    add_record_args,
    add_run_args,
    check_reference,
    load_run_config,
)
from bench.config import BenchConfig
from bench.figure_workers import FigureWorkers
from bench.logfile import LOG_COLUMNS
from bench.logwriter import write_csv_whole
from bench.mf4log import apply_log_format, require_for
from bench.offline import RunResult, RunSpec, run_offline
from bench.records import (
    Target,
    check_space,
    check_ticks,
    choose,
    finish_record,
    prune,
    staged,
    start_record,
    write_json,
)
from bench.report import report
from bench.timing import run_latency
from sim_bus.diverged import PlantDiverged

FIGURE_WORKERS = 1  # processes drawing the ten figures: one (a second costs its own
# matplotlib import, 0.6 s CPU: slower on this shared 2-core machine, benchmarks/bench_simulate.py)


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "simulate",
        help="offline closed-loop run in virtual time, with log, summary and figures",
        description="Run plant, estimator and controller in lockstep virtual time; write "
        "DIR/log.csv, DIR/summary.json and the paper's Figs. 1-10.",
    )
    add_run_args(p)
    add_record_args(p, "--out", "runs/simulate/")
    add_log_format_arg(p)
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    p.set_defaults(func=run)


def spec_from_args(args: argparse.Namespace, cfg: BenchConfig,
                   controller: str | None = None) -> RunSpec:
    return RunSpec(
        plant=args.plant,
        controller=controller or args.controller,
        state=args.state,
        trajectory=args.trajectory,
        duration=args.duration,
        seed=args.seed,
        changes=tuple(args.change),
        latency=run_latency(cfg, args.latency),
        valve_policy=args.valve_policy or cfg.timing.valve_policy,
        gains=args.gains,
        bus_frames=args.bus_frames,
    )


def save_run(result: RunResult, out: Path, plots: bool = True, log_format: str = "csv",
             summary: bool = True, figures: FigureWorkers | None = None) -> dict:
    """Write log.csv (and/or log.mf4) and meta.json, then summary.json and the figures; return
    the summary (none with ``summary=False``). figures: workers that draw the figures while
    this process writes the log (``bench.figure_workers``)."""
    out.mkdir(parents=True, exist_ok=True)
    log = result.log.to_log()
    if plots and figures is not None:
        figures.submit(log, out, result.truth)
    write_csv_whole(out / "log.csv", log.columns, log.data)
    write_json(out / "meta.json", {"truth": result.truth, "extra": result.extra})
    apply_log_format(out, log_format)
    s = report(out, plots=plots and figures is None, log=log) if summary else {}
    if plots and figures is not None:
        figures.wait()
    return s


def prepare(args: argparse.Namespace, runs: int = 1, cfg: BenchConfig | None = None):
    """An offline command's config (``cfg``, or the arguments'), checked inputs and output
    place, before anything runs: (cfg, target)."""
    cfg = load_run_config(args) if cfg is None else cfg
    check_reference(cfg, args.trajectory, args.duration)
    require_for(getattr(args, "log_format", None) or cfg.log.format)
    n = check_ticks(args.duration, cfg.loop.dt, len(LOG_COLUMNS))
    target = choose(args.out, args.overwrite)
    retain(target, args)  # first: the room it makes counts
    check_space(target.exists_above(), runs * n, len(LOG_COLUMNS))
    return cfg, target


def record_fields(args: argparse.Namespace, cfg) -> dict:
    return {"plant": args.plant, "state": args.state, "seed": args.seed,
            "trajectory": args.trajectory or cfg.reference.trajectory,
            "waypoints": args.waypoints, "duration_s": args.duration,
            "changes": [list(c) for c in args.change], "interface": None, "channel": None}


def retain(target: Target, args: argparse.Namespace) -> None:
    """The parent's retention (--keep-runs, --keep-gib) once the new run is in place."""
    if target.parent:
        keep_bytes = None if args.keep_gib is None else int(args.keep_gib * 2**30)
        prune(target.arg, args.keep_runs, keep_bytes)


def run(args: argparse.Namespace) -> int:
    cfg, target = prepare(args)
    spec = spec_from_args(args, cfg)
    # the figures' processes import matplotlib on the other core while this one simulates
    with FigureWorkers(0 if args.no_plots else FIGURE_WORKERS) as figures:
        return _run(args, cfg, target, spec, figures)


def _run(args: argparse.Namespace, cfg: BenchConfig, target: Target, spec: RunSpec,
         figures: FigureWorkers) -> int:
    diverged: PlantDiverged | None = None
    try:
        result = run_offline(cfg, spec, progress=True)
    except PlantDiverged as exc:  # keep the ticks before it, say so, exit 8
        diverged = exc
        result = exc.partial
    with staged(target) as (stage, final):
        rec = start_record(stage, "simulate", cfg, getattr(args, "command_line", None),
                           controller=spec.controller,
                           **record_fields(args, cfg))
        fmt = args.log_format or cfg.log.format
        if diverged is not None:
            save_run(result, stage, plots=False, log_format=fmt, summary=len(result.log) > 0)
            finish_record(stage, rec, exit_code=diverged.exit_code, error=str(diverged),
                          ticks=len(result.log))
        else:
            summary = save_run(result, stage, plots=not args.no_plots, log_format=fmt,
                               figures=figures)
            finish_record(stage, rec, exit_code=0)
    retain(target, args)
    if diverged is not None:
        print(f"rac simulate: error: {diverged} ({len(result.log)} ticks in {final})",
              file=sys.stderr)
        return diverged.exit_code
    print(
        f"{spec.controller} on the {spec.plant} model ({spec.state} state, latency "
        f"{spec.latency * 1e6:.0f} us {spec.valve_policy}), {spec.duration:g} s: "
        f"RMS error {summary['rms_error_um']:.2f} um, second half "
        f"{summary['rms_error_second_half_um']:.2f} um, max |u| {summary['max_abs_u']:.2f} V, "
        f"{summary['real_time_factor']:.1f}x real time -> {final}"
    )
    return 0
