"""The `rac` command: one module per subcommand, registered here explicitly."""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

import bench.can_first  # noqa: F401  (first: python-can without asammdf's import)
from bench.errors import BenchError

#: the subcommands, each a module bench.cli.NAME with add_subparser(sub)
SUBCOMMANDS = ("simulate", "report", "runs", "compare", "robustness", "sim", "run", "ctl",
               "demo", "check", "excite", "identify", "sweep", "tune", "fmu", "resim",
               "convert", "panel")


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The parser of every subcommand, or of ``only`` (its module alone is imported: a
    command does not pay for the others' imports)."""
    parser = argparse.ArgumentParser(
        prog="rac",
        description="Robust adaptive control of an electro-hydraulic servo bench over CAN.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in SUBCOMMANDS if only is None else (only,):
        importlib.import_module(f"bench.cli.{name}").add_subparser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; our own errors print one clear line and exit with their code (2 unless
    they carry another: docs/safety.md), anything else is a bug and raises."""
    argv = list(sys.argv[1:] if argv is None else argv)
    only = argv[0] if argv and argv[0] in SUBCOMMANDS else None
    args = build_parser(only).parse_args(argv)
    args.command_line = ["rac", *argv]  # for the run's record
    try:
        return int(args.func(args) or 0)
    except BenchError as exc:
        print(f"rac {args.command}: error: {exc}", file=sys.stderr)
        return int(getattr(exc, "exit_code", 2))


if __name__ == "__main__":
    sys.exit(main())
