"""The `rac` command: one module per subcommand, registered here explicitly."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

import bench.cli.can_first  # noqa: F401  (first: python-can without asammdf's import)
from bench.cli import (
    check,
    compare,
    convert,
    ctl,
    demo,
    excite,
    fmu,
    identify,
    panel,
    report,
    resim,
    robustness,
    run,
    runs,
    sim,
    simulate,
    sweep,
    tune,
)
from bench.errors import BenchError

SUBCOMMANDS = (simulate, report, runs, compare, robustness, sim, run, ctl, demo, check, excite,
               identify, sweep, tune, fmu, resim, convert, panel)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rac",
        description="Robust adaptive control of an electro-hydraulic servo bench over CAN.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in SUBCOMMANDS:
        module.add_subparser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; our own errors print one clear line and exit with their code (2 unless
    they carry another: docs/safety.md), anything else is a bug and raises."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    args.command_line = ["rac", *argv]  # for the run's record
    try:
        return int(args.func(args) or 0)
    except BenchError as exc:
        print(f"rac {args.command}: error: {exc}", file=sys.stderr)
        return int(getattr(exc, "exit_code", 2))


if __name__ == "__main__":
    sys.exit(main())
