"""`rac report DIR`: redraw the figures and the summary from a run's log."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from bench.errors import BenchError
from bench.report import report


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("report", help="redraw figures and summary.json from DIR/log.csv")
    p.add_argument("dir", metavar="DIR", help="a run directory holding log.csv")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    out = Path(args.dir)
    if not (out / "log.csv").is_file():
        raise BenchError(f"{out}/log.csv not found")
    summary = report(out)
    print(json.dumps(summary, indent=2))
    return 0
