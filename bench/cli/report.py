"""`rac report DIR`: redraw the figures and the summary from a run's log.

A run killed before it wrote ``log.csv`` (SIGKILL, a power cut, a full disk) left ``log.bin``
(complete to its last flush, 0.1 s) and ``log.columns.json``: the report then recovers
``log.csv`` from them first. A log or meta file that cannot be read is an error naming it.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from bench.errors import BenchError
from bench.logwriter import bin_to_csv, read_bin
from bench.records import RecordWriteError, read_record, write_json
from bench.report import report


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("report", help="redraw figures and summary.json from DIR/log.csv or log.mf4 "
                       "(recovering it from log.bin after a killed run)")
    p.add_argument("dir", metavar="DIR", help="a run directory holding log.csv, log.mf4 or log.bin")
    p.add_argument("--no-plots", action="store_true", help="the summary only")
    p.set_defaults(func=run)


def recover(out: Path) -> int | None:
    """log.csv from log.bin when log.csv is missing; the rows recovered (None: nothing to do)."""
    if any((out / f).is_file() for f in ("log.csv", "log.mf4")) or not (out / "log.bin").is_file():
        return None
    try:
        log = read_bin(out)
    except (OSError, ValueError) as exc:  # log.columns.json missing or bad
        raise BenchError(f"{out}/log.bin: cannot be read: {exc}") from exc
    try:
        bin_to_csv(out)
    except OSError as exc:
        raise RecordWriteError(f"{out}/log.csv: not written: {exc.strerror or exc}") from exc
    rec = read_record(out)
    if rec is not None and not rec.get("complete"):
        rec["recovered_rows"] = len(log)
        try:
            write_json(out / "run.json", rec)
            if not (out / "meta.json").is_file():
                write_json(out / "meta.json", meta_from_record(rec, len(log)))
        except OSError as exc:
            raise RecordWriteError(f"{out}: not written: {exc.strerror}") from exc
    return len(log)


def meta_from_record(rec: dict, rows: int) -> dict:
    """meta.json for a run killed before it wrote one, from its run.json: the reference
    values as `rac run` (nominal data) or `rac demo` (the simulated plant) would give them."""
    cfg = rec.get("config") or {}
    ref = cfg.get("plant" if rec.get("kind") == "demo" else "nominal") or {}
    extra = {k: rec.get(k) for k in ("kind", "mode", "controller", "gains", "plant", "seed",
                                     "duration_s", "interface", "channel", "build")}
    return {"truth": {k: ref.get(k) for k in ("eta", "beta", "b")},
            "extra": {**extra, "ticks": rows, "reason": "killed: recovered from log.bin"}}


def run(args: argparse.Namespace) -> int:
    out = Path(args.dir)
    if not out.is_dir():
        raise BenchError(f"{out}: not a directory")
    rows = recover(out)
    if rows is not None:
        print(f"rac report: recovered {rows} rows from {out}/log.bin into log.csv",
              file=sys.stderr)
    if not any((out / f).is_file() for f in ("log.csv", "log.mf4")):
        raise BenchError(f"{out}/log.csv not found (nor log.mf4, nor log.bin to recover it from)")
    try:
        summary = report(out, plots=not args.no_plots)
    except json.JSONDecodeError as exc:
        raise BenchError(f"{out}/meta.json: not valid JSON: {exc}") from exc
    except ValueError as exc:  # read_csv and summary name the file and the row
        hint = ""
        if (out / "log.bin").is_file():
            hint = " (log.bin is there: remove log.csv and `rac report` recovers it from that)"
        raise BenchError(f"{exc}{hint}") from exc
    except OSError as exc:
        raise RecordWriteError(f"{out}: report not written: {exc.strerror or exc}") from exc
    print(json.dumps(summary, indent=2))
    return 0
