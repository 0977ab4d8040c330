"""`rac robustness`: every controller on the suite's plant cases; markdown table + figure."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from bench.cli.common import add_record_args
from bench.cli.simulate import retain
from bench.config import BenchConfig, load_config
from bench.errors import ConfigError
from bench.records import Target, choose, finish_record, staged, start_record
from bench.robustness import (
    CASES,
    CONTROLLERS,
    Case,
    Job,
    case_by_name,
    figure,
    markdown,
    run_suite,
    target_misses,
)
from bench.timing import run_latency


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "robustness",
        help="every controller on the robustness suite's plant cases (virtual time)",
        description="Runs each controller on each plant case at each latency (10 s of the "
        "paper sine unless the case says otherwise, estimated state, data-sheet priors) and "
        "prints one markdown table per latency; writes robustness.md, results.json and "
        "robustness.png, with run.json, to a run directory (--out, as `rac simulate`'s).",
    )
    p.add_argument("--controllers", default=",".join(CONTROLLERS),
                   help=f"comma-separated subset of {','.join(CONTROLLERS)} (default all)")
    p.add_argument("--cases", default="all",
                   help="comma-separated case names (default all; --list shows them)")
    p.add_argument("--latencies", default="0,model,tick",
                   help="comma-separated latencies: seconds, 'model' ([timing], 0.505 ms by "
                   "default) or 'tick' (default 0,model,tick)")
    p.add_argument("--jobs", type=int, default=2, help="processes (default 2)")
    p.add_argument("--reuse", metavar="DIR",
                   help="an earlier run's directory (or its results.json): its rows for the "
                   "controllers not run now join the tables and the figure, marked reused")
    add_record_args(p, "--out", "runs/robustness/")
    p.add_argument("--list", action="store_true", help="list the cases and exit")
    p.set_defaults(func=run)


def prepare(args: argparse.Namespace
            ) -> tuple[list[str], list[Case], list[float], BenchConfig, Target]:
    """Controllers, cases, latencies [s], the config and where the results go, from the
    arguments; a ConfigError (or RecordError) before anything runs."""
    controllers = [c.strip() for c in args.controllers.split(",") if c.strip()]
    if not controllers or any(c not in CONTROLLERS for c in controllers):
        raise ConfigError(f"--controllers: expected a comma-separated subset of "
                          f"{','.join(CONTROLLERS)}, not {args.controllers!r}")
    try:
        cases = (list(CASES) if args.cases == "all"
                 else [case_by_name(n.strip()) for n in args.cases.split(",") if n.strip()])
    except KeyError as exc:
        raise ConfigError(f"--cases: {exc.args[0]}") from None
    if not cases:
        raise ConfigError("--cases: no case named")
    cfg = load_config()
    lats = []
    for v in args.latencies.split(","):
        v = v.strip()
        try:
            value: float | str = float(v)
        except ValueError:
            value = v
        lats.append(run_latency(cfg, value))
    if args.jobs < 1:
        raise ConfigError("--jobs must be >= 1")
    return controllers, cases, lats, cfg, choose(args.out, args.overwrite)


def run(args: argparse.Namespace) -> int:
    if args.list:
        for c in CASES:
            print(f"{c.name:20s} {c.what}")
        return 0
    controllers, cases, lats, cfg, target = prepare(args)
    total = len(cases) * len(controllers) * len(lats)
    count = [0]

    def progress(job: Job, out: dict[str, Any]) -> None:
        count[0] += 1
        sys.stderr.write(f"\r{count[0]}/{total} {job.case.name} {job.controller} "
                         f"{job.latency * 1e3:.3g} ms: {out['rms_um']:.3g} um        ")
        sys.stderr.flush()

    reused = _reused(args.reuse, cases, controllers, lats) if args.reuse else {}
    results = run_suite(cases, controllers, lats, jobs=args.jobs, progress=progress)
    sys.stderr.write("\n")
    results.update(reused)
    ran = controllers
    controllers = [k for k in CONTROLLERS if k in ran or any(r[1] == k for r in reused)]
    text = markdown(results, cases, controllers, lats)
    misses = []
    for lat in lats:
        misses += [f"latency {lat * 1e3:.3g} ms: {m}" for m in target_misses(results, cases, lat)]
    text += "\nTargets (docs/controller.md): " + ("all met." if not misses else
                                                  "missed:\n- " + "\n- ".join(misses)) + "\n"
    if reused:
        names = sorted({k[1] for k in reused})
        text += f"\nReused from {args.reuse} (not run now): {', '.join(names)}.\n"
    rows = [{"case": k[0], "controller": k[1], "latency_s": k[2], **_jsonable(v)}
            for k, v in results.items()]
    with staged(target) as (out, final):
        rec = start_record(out, "robustness", cfg, getattr(args, "command_line", None),
                           controller=",".join(controllers), plant=f"{len(cases)} cases",
                           cases=[c.name for c in cases],
                           latencies_s=lats, reused_from=args.reuse)
        (out / "robustness.md").write_text(text, encoding="utf-8")
        (out / "results.json").write_text(json.dumps(rows, indent=1), encoding="utf-8")
        figure(results, cases, controllers, lats, str(out / "robustness.png"))
        finish_record(out, rec, exit_code=0, targets_missed=len(misses))
    retain(target, args)
    print(text)
    print(f"-> {final}/robustness.md, {final}/results.json, {final}/robustness.png")
    return 0


def _reused(path: str, cases: list[Case], controllers: list[str], lats: list[float],
            ) -> dict[tuple[str, str, float], dict[str, Any]]:
    """An earlier run's rows for these cases and latencies, of the controllers not run now
    (``reused`` true in each); ConfigError when the file is missing or not such a table."""
    src = Path(path)
    src = src / "results.json" if src.is_dir() else src
    try:
        rows = json.loads(src.read_text(encoding="utf-8"))
        by_key = {(r["case"], r["controller"], round(r["latency_s"] * 1e9)): r for r in rows}
    except (OSError, ValueError, TypeError, KeyError) as exc:
        raise ConfigError(f"--reuse {path}: not a robustness results.json ({exc})") from None
    out: dict[tuple[str, str, float], dict[str, Any]] = {}
    for k in (k for k in CONTROLLERS if k not in controllers and any(x[1] == k for x in by_key)):
        for lat in lats:
            for c in cases:
                r = by_key.get((c.name, k, round(lat * 1e9)))
                if r is None:
                    raise ConfigError(f"--reuse {path}: no row for {k} in case {c.name!r} at "
                                      f"{lat * 1e3:.3g} ms")
                v = {n: x for n, x in r.items() if n not in ("case", "controller", "latency_s")}
                for n in ("rms_um", "max_um"):
                    v[n] = math.inf if v.get(n) is None else v[n]  # _jsonable wrote inf as null
                out[(c.name, k, lat)] = {**v, "reused": True}
    return out


def _jsonable(v: Any) -> Any:
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    return v
