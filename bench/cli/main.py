"""The `rac` command: one module per subcommand, registered here explicitly."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from bench.cli import check, compare, ctl, demo, report, robustness, run, sim, simulate
from bench.errors import BenchError

SUBCOMMANDS = (simulate, report, compare, robustness, sim, run, ctl, demo, check)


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
    """Entry point; our own errors print one clear line, anything else is a bug and raises."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except BenchError as exc:
        print(f"rac {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
