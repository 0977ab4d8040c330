"""`rac sweep SPEC.toml`: grid / Monte Carlo over plant parameters and controllers (bench.sweep)."""

from __future__ import annotations

import argparse
from pathlib import Path

from bench.cli.common import positive_int
from bench.parquet_table import require_pyarrow
from bench.sweep import TABLE_FORMATS, expand, figures, load_spec, run_sweep


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "sweep",
        help="grid or Monte Carlo over plant parameters x controllers, in virtual time",
        description="Runs every combination of a spec's [grid] (and [monte_carlo] samples), "
        "one offline run each; writes DIR/results.csv or .parquet (one row per run, resumable: "
        "finished runs are not rerun) and box/heat-map figures. Dask distributed when installed "
        "(pip install -e '.[scale]'), else a local process pool.",
    )
    p.add_argument("spec", metavar="SPEC.toml")
    p.add_argument("--out", metavar="DIR", default="runs/sweep")
    p.add_argument("--engine", choices=("auto", "local", "dask"), default="auto")
    p.add_argument("--workers", type=positive_int, default=2, help="processes (2)")
    p.add_argument("--scheduler", metavar="ADDRESS", default=None,
                   help="a running Dask scheduler (default: a LocalCluster of --workers)")
    p.add_argument("--format", choices=TABLE_FORMATS, default="csv",
                   help="the table: DIR/results.csv or DIR/results.parquet (pyarrow: "
                   "pip install -e '.[scale]')")
    p.add_argument("--batch", type=positive_int, default=None, metavar="N",
                   help="runs per worker task (default: about 8 tasks per worker, <= 8 runs)")
    p.add_argument("--no-plots", action="store_true")
    p.set_defaults(func=run)


def prepare(args: argparse.Namespace) -> list[dict]:
    spec = load_spec(args.spec)
    runs = expand(spec)
    if args.format == "parquet":
        require_pyarrow()  # a missing extra is said before anything runs
    return runs


def run(args: argparse.Namespace) -> int:
    runs = prepare(args)
    out = Path(args.out)
    engine = "dask" if args.scheduler else args.engine
    table = out / f"results.{args.format}"
    rows = run_sweep(runs, table, engine, args.workers, args.scheduler, progress=True,
                     fmt=args.format, batch=args.batch)
    made = [] if args.no_plots else figures(rows, list(load_spec(args.spec).get("grid", {})),
                                            out)
    worst = max(float(r["rms_um"]) for r in rows)
    print(f"{len(rows)} runs -> {table}"
          + "".join(f", {p}" for p in made) + f"; worst second-half RMS {worst:.3g} um")
    return 0
