"""`rac convert TRACE OUT.mf4`: a recorded CAN trace as an MF4, decoded with our DBC."""

from __future__ import annotations

import argparse
from pathlib import Path

from bench.errors import ConfigError


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("convert", help="a recorded CAN trace (.blf, .asc, .log) as a decoded MF4",
                       description="Decode a python-can trace with the DBC into an MF4 of "
                       "physical signals with their units (asammdf: the [mf4] extra).")
    p.add_argument("trace", metavar="TRACE", help="the trace: .blf, .asc, .log, .trc, .csv")
    p.add_argument("out", metavar="OUT.mf4", help="the MF4 to write (replaced if there)")
    p.add_argument("--dbc", metavar="FILE", help="the CAN database (default: ours)")
    p.add_argument("--raw", action="store_true",
                   help="keep the frames as a bus-logging group (the DBC attached) instead")
    p.set_defaults(func=run)


def prepare(args: argparse.Namespace) -> tuple[Path, Path]:
    trace, out = Path(args.trace), Path(args.out)
    if not trace.is_file():
        raise ConfigError(f"{trace}: no such trace file")
    if out.suffix.lower() != ".mf4":
        raise ConfigError(f"{out}: the output's name ends in .mf4")
    if args.dbc is not None and not Path(args.dbc).is_file():
        raise ConfigError(f"--dbc {args.dbc}: no such file")
    return trace, out


def run(args: argparse.Namespace) -> int:
    from bench.mf4log import convert_trace

    trace, out = prepare(args)
    path, channels = convert_trace(trace, out, args.dbc, raw=args.raw)
    print(f"rac convert: {trace} -> {path} ({channels} channels"
          f"{', raw bus logging' if args.raw else ', decoded'})")
    return 0
