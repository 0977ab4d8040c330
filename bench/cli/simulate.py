"""`rac simulate`: the paper's experiment offline, in virtual time, with the report."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from bench.cli.common import add_run_args, load_run_config
from bench.config import BenchConfig
from bench.offline import RunResult, RunSpec, run_offline
from bench.report import report
from bench.timing import run_latency


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "simulate",
        help="offline closed-loop run in virtual time, with log, summary and figures",
        description="Run plant, estimator and controller in lockstep virtual time; write "
        "DIR/log.csv, DIR/summary.json and the paper's Figs. 1-10.",
    )
    add_run_args(p)
    p.add_argument("--out", metavar="DIR", default="runs/simulate", help="output directory")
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
    )


def save_run(result: RunResult, out: Path, plots: bool = True) -> dict:
    """Write log.csv and meta.json, then summary.json and the figures; return the summary."""
    out.mkdir(parents=True, exist_ok=True)
    result.log.write_csv(out / "log.csv")
    meta = {"truth": result.truth, "extra": result.extra}
    (out / "meta.json").write_text(json.dumps(meta, indent=2) + "\n", encoding="utf-8")
    return report(out, plots=plots)


def run(args: argparse.Namespace) -> int:
    cfg = load_run_config(args)
    spec = spec_from_args(args, cfg)
    result = run_offline(cfg, spec, progress=True)
    summary = save_run(result, Path(args.out), plots=not args.no_plots)
    print(
        f"{spec.controller} on the {spec.plant} model ({spec.state} state, latency "
        f"{spec.latency * 1e6:.0f} us {spec.valve_policy}), {spec.duration:g} s: "
        f"RMS error {summary['rms_error_um']:.2f} um, second half "
        f"{summary['rms_error_second_half_um']:.2f} um, max |u| {summary['max_abs_u']:.2f} V, "
        f"{summary['real_time_factor']:.1f}x real time -> {args.out}"
    )
    return 0
