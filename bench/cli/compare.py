"""`rac compare`: several controllers on the same plant, one table and one overlay plot."""

from __future__ import annotations

import argparse
from pathlib import Path

from bench.cli.common import add_run_args, load_run_config
from bench.cli.simulate import save_run, spec_from_args
from bench.logfile import read_csv
from bench.offline import CONTROLLERS, run_offline
from bench.report import compare_table


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "compare",
        help="run several controllers on the same plant; markdown table + overlay plot",
    )
    add_run_args(p, controller=False)
    p.add_argument(
        "--controllers", default=",".join(CONTROLLERS),
        help=f"comma-separated subset of {','.join(CONTROLLERS)} (default all)",
    )
    p.add_argument("--out", metavar="DIR", default="runs/compare")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    cfg = load_run_config(args)
    names = [c.strip() for c in args.controllers.split(",") if c.strip()]
    out = Path(args.out)
    summaries, logs = {}, {}
    for name in names:
        spec = spec_from_args(args, cfg, controller=name)
        result = run_offline(cfg, spec, progress=True)
        summaries[name] = save_run(result, out / name, plots=False)
        logs[name] = read_csv(out / name / "log.csv")
    table = compare_table(summaries)
    (out / "compare.md").write_text(table + "\n", encoding="utf-8")
    from bench.plots import compare_plot  # matplotlib loads only when a plot is drawn

    compare_plot(logs, out / "compare.png")
    timing = spec_from_args(args, cfg, controller=CONTROLLERS[0])  # the same for every one
    print(f"{args.plant} model, {args.state} state, {args.duration:g} s, latency "
          f"{timing.latency * 1e6:.0f} us {timing.valve_policy}\n")
    print(table)
    print(f"\n-> {out}/compare.md, {out}/compare.png")
    return 0
