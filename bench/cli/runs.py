"""`rac runs DIR`: the runs in a directory, one line each, newest first (or ``--json``)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from bench.records import list_runs


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("runs", help="list the runs in DIR: start, duration, controller, "
                       "plant, outcome, RMS, overruns; newest first")
    p.add_argument("dir", metavar="DIR", help="a parent of run directories (or one run)")
    p.add_argument("--json", action="store_true", help="one JSON list instead of lines")
    p.add_argument("--kind", choices=("run", "demo", "simulate", "compare", "resim"),
                   help="only runs of this command")
    p.add_argument("--controller", help="only runs of this controller")
    p.add_argument("--state", help="only runs that ended in this state (SAFE, FAULT, ...)")
    p.add_argument("--incomplete", action="store_true",
                   help="only incomplete runs (killed: `rac report DIR` recovers them)")
    p.add_argument("--last", type=int, metavar="N", help="only the newest N")
    p.set_defaults(func=run)


def _keep(r: dict[str, Any], args: argparse.Namespace) -> bool:
    return ((args.kind is None or r["kind"] == args.kind)
            and (args.controller is None or r["controller"] == args.controller)
            and (args.state is None or (r["final_state"] or "").upper() == args.state.upper())
            and (not args.incomplete or not r["complete"]))


def _fmt(x: Any, spec: str, missing: str = "-") -> str:
    return missing if x is None else format(x, spec)


def line(r: dict[str, Any]) -> str:
    if not r["complete"]:
        outcome = "INCOMPLETE (killed? `rac report` recovers it)"
        if r["recovered_rows"] is not None:
            outcome = f"INCOMPLETE, recovered {r['recovered_rows']} rows"
    elif r["error"]:
        outcome = f"ERROR: {r['error']}"
    else:
        outcome = f"{r['final_state'] or 'done'} [{r['fault'] or 'NONE'}]"
    return (f"{r['name']:<24} {r['started_utc'] or '-':<20} {_fmt(r['duration_s'], '8.3f'):>8} s"
            f"  {r['kind'] or '-':<8} {r['controller'] or '-':<8} {r['plant'] or '-':<20}"
            f" rms2 {_fmt(r['rms_second_half_um'], '8.2f'):>8} um"
            f"  overruns {_fmt(r['overruns'], 'd'):>4}  {outcome}")


def run(args: argparse.Namespace) -> int:
    runs = [r for r in list_runs(Path(args.dir)) if _keep(r, args)]
    if args.last is not None:
        runs = runs[: max(args.last, 0)]
    if args.json:
        print(json.dumps(runs, indent=2))
    else:
        for r in runs:
            print(line(r))
    return 0
