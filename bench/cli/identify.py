"""`rac identify DIR`: fit the full model's uncertain parameters to a recorded run."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from bench.cli.common import add_config_arg, positive_float
from bench.config import BenchConfig, load_config
from bench.errors import ConfigError
from bench.identify import CHANNELS, FIT_PARAMS, figure, fit, load_record, markdown, toml_fragment
from bench.records import write_json
from sim_bus.params import PlantParams


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "identify",
        help="fit the plant model's uncertain parameters to a recorded run (scipy)",
        description="Multiple-shooting least squares of the full plant model on a run's "
        "log.csv (docs/commissioning.md): parameters with 95 %% intervals and correlations, "
        "which of them this run makes identifiable, the fit against the data as a figure, "
        "and a TOML fragment --config takes. The starting point (the data sheet) is the "
        "config's [plant].",
    )
    p.add_argument("run_dir", metavar="DIR",
                   help="a run directory (or its log.csv, or a CAN trace .asc/.blf/.log/.trc); "
                   "each command is placed where it acted: from the run's meta.json, the "
                   "config's [timing] for a real-time run's or a trace's")
    p.add_argument("--out", metavar="FILE.toml", default=None,
                   help="the fragment (default DIR/identified.toml); the report and figure "
                   "go next to it")
    p.add_argument("--params", default=",".join(FIT_PARAMS),
                   help="comma-separated plant parameters to fit (default: "
                   f"{','.join(FIT_PARAMS)})")
    p.add_argument("--segment", type=positive_float, default=0.2, metavar="S",
                   help="shooting segment length [s] (default 0.2)")
    p.add_argument("--skip", type=positive_float, default=0.5, metavar="S",
                   help="seconds at the start left out (the start-up blend; default 0.5)")
    p.add_argument("--max-seconds", type=positive_float, default=None, metavar="S",
                   help="fit only this much of the record after --skip (faster)")
    p.add_argument("--channels", default="y,p1,p2",
                   help="what the residuals compare: a subset of y,p1,p2 (y alone: what the "
                   "paper's adaptation sees; default all three)")
    p.add_argument("--max-nfev", type=int, default=60, help="optimiser evaluations (60)")
    add_config_arg(p)
    p.set_defaults(func=run)


def prepare(args: argparse.Namespace
            ) -> tuple[list[str], BenchConfig, Path, tuple[str, ...]]:
    """Names to fit, the starting parameters, the fragment's path and the residuals'
    channels; checked before anything runs."""
    names = [n.strip() for n in args.params.split(",") if n.strip()]
    valid = PlantParams.param_names()
    bad = [n for n in names if n not in valid]
    if not names or bad:
        raise ConfigError(f"--params: unknown {bad or 'none given'}; one of {', '.join(valid)}")
    chans = [c.strip() for c in args.channels.split(",") if c.strip()]
    if not chans or any(c not in CHANNELS for c in chans) or len(set(chans)) != len(chans):
        raise ConfigError(f"--channels: a subset of {','.join(CHANNELS)}, not {args.channels!r}")
    if args.max_nfev < 1:
        raise ConfigError("--max-nfev must be >= 1")
    cfg = load_config(args.config)
    src = Path(args.run_dir)
    out = Path(args.out) if args.out else (src if src.is_dir() else src.parent) / "identified.toml"
    return names, cfg, out, tuple(chans)


def run(args: argparse.Namespace) -> int:
    names, cfg, out, chans = prepare(args)
    base = cfg.plant
    rec = load_record(args.run_dir, cfg)
    if args.max_seconds is not None:
        rec = rec.head(args.skip + args.max_seconds)
    res = fit(rec, base, names, segment_s=args.segment, skip_s=args.skip,
              max_nfev=args.max_nfev, channels=chans)
    truth = simulated_truth(Path(args.run_dir))
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(toml_fragment(res, str(args.run_dir)), encoding="utf-8")
    text = markdown(res, truth)
    stem = out.with_suffix("")
    Path(f"{stem}.md").write_text(text, encoding="utf-8")
    figure(res, rec, f"{stem}.png")
    write_json(Path(f"{stem}.json"), {
        "identifiable": list(res.identifiable),
        "parameters": {n: {"start": res.start[n], "value": res.values[n],
                           "rel_std": _finite(res.rel_std[n]),
                           "rel_std_all_free": _finite(res.rel_std_all[n]),
                           "interval95": [_finite(x) for x in res.interval(n)]}
                       for n in res.names},
        "correlation": {"names": list(res.identifiable),
                        "matrix": [[_finite(x) for x in row] for row in res.corr.tolist()]},
        "rms": res.rms, "rms_start": res.rms_start, "nfev": res.nfev, **res.info})
    print(text)
    print(f"-> {out}, {stem}.md, {stem}.png, {stem}.json")
    return 0


def simulated_truth(run_dir: Path) -> PlantParams | None:
    """The plant a simulated run ran on (its run.json's config, with changes at t = 0), for
    the report's 'true' column; None for a bench run or when it is not known."""
    path = (run_dir if run_dir.is_dir() else run_dir.parent) / "run.json"
    try:
        rec = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if rec.get("kind") not in ("simulate", "excite") or "config" not in rec:
        return None
    try:
        p = PlantParams.from_dict(rec["config"]["plant"])
        for t, name, value in rec.get("changes") or []:
            if t > 0.0:
                return None  # changed mid-run: no one true value
            p = p.with_value(name, value)
    except (KeyError, TypeError, ValueError):
        return None
    return p


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None
