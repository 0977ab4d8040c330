"""`rac compare`: several controllers on the same plant, one table and one overlay plot."""

from __future__ import annotations

import argparse

from bench.cli.common import add_record_args, add_run_args
from bench.cli.simulate import prepare, record_fields, retain, save_run, spec_from_args
from bench.errors import ConfigError
from bench.logfile import read_csv
from bench.offline import CONTROLLERS, run_offline
from bench.records import finish_record, staged, start_record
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
    add_record_args(p, "--out", "runs/compare/")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    names = [c.strip() for c in args.controllers.split(",") if c.strip()]
    unknown = [n for n in names if n not in CONTROLLERS]
    if not names or unknown:
        raise ConfigError(f"--controllers: expected a comma-separated subset of "
                          f"{','.join(CONTROLLERS)}, not {args.controllers!r}")
    cfg, target = prepare(args, runs=len(names))
    specs = {name: spec_from_args(args, cfg, controller=name) for name in names}
    with staged(target) as (out, final):
        rec = start_record(out, "compare", cfg, getattr(args, "command_line", None),
                           controller=",".join(names),
                           **record_fields(args, cfg))
        summaries, logs = {}, {}
        for name, spec in specs.items():
            result = run_offline(cfg, spec, progress=True)
            summaries[name] = save_run(result, out / name, plots=False)
            logs[name] = read_csv(out / name / "log.csv")
        table = compare_table(summaries)
        (out / "compare.md").write_text(table + "\n", encoding="utf-8")
        from bench.plots import compare_plot  # matplotlib loads only when a plot is drawn

        compare_plot(logs, out / "compare.png")
        finish_record(out, rec, exit_code=0)
    retain(target, args)
    timing = specs[names[0]]  # the same for every one
    print(f"{args.plant} model, {args.state} state, {args.duration:g} s, latency "
          f"{timing.latency * 1e6:.0f} us {timing.valve_policy}\n")
    print(table)
    print(f"\n-> {final}/compare.md, {final}/compare.png")
    return 0
