"""`rac excite`: the identification experiment (bench.excite) offline, recorded like a run."""

from __future__ import annotations

import argparse
import dataclasses

from bench.cli.common import (
    add_record_args,
    add_run_args,
    load_run_config,
    positive_float,
    seed_arg,
)
from bench.cli.simulate import prepare, record_fields, retain, save_run, spec_from_args
from bench.config import config_from_table, merge_tables
from bench.excite import DESIGNS, Design, peaks
from bench.offline import run_offline
from bench.records import config_table, finish_record, staged, start_record, write_json


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "excite",
        help="identification experiment: multisine reference + command dither around the PID",
        description="Runs the identification experiment of docs/commissioning.md offline (a "
        "Schroeder multisine reference inside the stroke, velocity and acceleration limits, "
        "plus a 7-197 Hz command dither, closed loop around the PID); writes the run like "
        "`rac simulate` (log.csv, meta.json, summary, excite.json) for `rac identify DIR`. "
        "--design paper-sine: the paper's single sine, for comparison.",
    )
    add_run_args(p, controller=False)
    p.set_defaults(controller="pid", duration=6.0)
    p.add_argument("--design", choices=DESIGNS, default="multisine")
    p.add_argument("--y-max", type=positive_float, default=Design.y_max, metavar="M",
                   help=f"peak |y_d| [m] (default {Design.y_max:g})")
    p.add_argument("--v-max", type=positive_float, default=Design.v_max, metavar="M/S",
                   help=f"peak |v_d| [m/s] (default {Design.v_max:g})")
    p.add_argument("--dither", type=float, default=Design.dither_v, metavar="V",
                   help=f"amplitude of each of the 7 dither sines [V] (default "
                   f"{Design.dither_v:g}; 0: none)")
    p.add_argument("--dither-seed", type=seed_arg, default=0, help="the dither's phases")
    add_record_args(p, "--out", "runs/excite/")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    p.set_defaults(func=run)


def design_from_args(args: argparse.Namespace) -> Design:
    return Design(design=args.design, y_max=args.y_max, v_max=args.v_max,
                  dither_v=args.dither, seed=args.dither_seed)


def prepare_excite(args: argparse.Namespace):
    """(cfg, target, design, spec): the config with the design's reference merged over it,
    all checked before anything runs."""
    design = design_from_args(args)
    args.trajectory = design.trajectory()
    user = load_run_config(args)
    design.check(user.plant.stroke, user.plant.valve.u_max)
    cfg = config_from_table(merge_tables(config_table(user), design.config_table()), user.source)
    cfg, target = prepare(args, cfg=cfg)
    spec = dataclasses.replace(spec_from_args(args, cfg, controller="pid"),
                               dither=design.dither(),
                               gains=args.gains or ("control" if args.plant == "control"
                                                    else "full"))
    return cfg, target, design, spec


def run(args: argparse.Namespace) -> int:
    cfg, target, design, spec = prepare_excite(args)
    result = run_offline(cfg, spec, progress=True)
    log = result.log.to_log()
    reached = peaks(log, cfg.plant.valve.u_max, cfg.plant.stroke)
    with staged(target) as (stage, final):
        rec = start_record(stage, "excite", cfg, getattr(args, "command_line", None),
                           controller="pid", **record_fields(args, cfg))
        save_run(result, stage, plots=not args.no_plots)
        write_json(stage / "excite.json", {"design": design.__dict__,
                                           "dither": [list(d) for d in spec.dither],
                                           "reached": reached})
        (stage / "excite.toml").write_text(design.bench_fragment(spec.duration),
                                           encoding="utf-8")
        finish_record(stage, rec, exit_code=0)
    retain(target, args)
    verdict = "within the limits" if reached["within_limits"] else "OUTSIDE the limits"
    print(f"excite ({design.design}) {spec.duration:g} s on the {spec.plant} model: max |y| "
          f"{reached['max_abs_y_m'] * 1e3:.1f} mm, max |v| {reached['max_abs_v_m_s']:.3f} m/s, "
          f"max |u| {reached['max_abs_u_v']:.2f} V ({verdict}) -> {final}\n"
          f"next: rac identify {final}\n"
          f"on the bench: the run line in {final / 'excite.toml'}")
    return 0 if reached["within_limits"] else 1
