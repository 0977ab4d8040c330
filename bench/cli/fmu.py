"""`rac fmu export FILE.fmu`: our plant as an FMI 2.0 co-simulation FMU (docs/interop.md)."""

from __future__ import annotations

import argparse
from pathlib import Path

from bench.cli.common import add_config_arg
from bench.config import BenchConfig, load_config
from bench.errors import ConfigError


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("fmu", help="FMUs: export our plant as an FMI 2.0 co-simulation FMU",
                       description="Functional Mock-up Units (FMI 2.0 co-simulation). An FMU "
                       "as the plant: `rac simulate --plant fmu:FILE.fmu`, `rac sim --plant "
                       "fmu:FILE.fmu`.")
    actions = p.add_subparsers(dest="fmu_command", required=True, metavar="ACTION")
    e = actions.add_parser("export", help="write our plant as FILE.fmu (pythonfmu)",
                           description="Write the full or the control model, with the "
                           "config's [plant] parameters, as an FMI 2.0 co-simulation FMU: "
                           "input u [V]; outputs y [m], v [m/s], a [m/s2], p1, p2, ps, pt "
                           "[Pa] (true values), spool [V]; parameter y0 [m].")
    e.add_argument("file", metavar="FILE.fmu", help="the FMU to write (replaced if there)")
    e.add_argument("--plant", choices=("full", "control"), default="full",
                   help="the model to export (default full)")
    add_config_arg(e)
    p.set_defaults(func=run)


def prepare(args: argparse.Namespace) -> tuple[BenchConfig, Path]:
    """The config and the output file, checked before anything is built."""
    cfg = load_config(args.config)
    out = Path(args.file)
    if out.suffix != ".fmu":
        raise ConfigError(f"{out}: an FMU's file name ends in .fmu")
    if out.is_dir():
        raise ConfigError(f"{out}: is a directory")
    return cfg, out


def run(args: argparse.Namespace) -> int:
    from bench.fmu_export import export_fmu, validate

    cfg, out = prepare(args)
    path = export_fmu(cfg, out, args.plant)
    problems = validate(path)
    for problem in problems:
        print(f"rac fmu export: fmpy validation: {problem}")
    print(f"rac fmu export: the {args.plant} plant ({cfg.source}) -> {path}"
          + ("" if problems else "; fmpy's validation passes" if problems is not None
             else " (fmpy not installed: not validated)"))
    return 1 if problems else 0
