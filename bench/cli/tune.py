"""`rac tune`: gains over the identified plant's uncertainty (bench.tune); a --config fragment."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from bench.cli.common import positive_float, positive_int, seed_arg
from bench.errors import ConfigError
from bench.tune import figure, load_plant, markdown, toml_fragment, tune


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "tune",
        help="tune a controller's gains on the identified plant across its uncertainty",
        description="Coordinate search of a controller's gains (bench.robustness.KNOBS: the "
        "PID's kp, ki, ka, kff_a, block; the ARC's k1, ki, k3; the RAC's k, k1, gamma) from "
        "the config's set, judged by the worst case (or --quantile) of the second-half RMS "
        "over the identified plant and Latin-hypercube samples of its remaining uncertainty "
        "(the fit's intervals from identified.json next to --plant); writes the gains as a "
        "--config fragment, a table (.md), the figures that justify them (.png) and .json.",
    )
    p.add_argument("--controller", default="pid", choices=("pid", "arc", "rac"))
    p.add_argument("--plant", required=True, metavar="FILE.toml",
                   help="an identified fragment (rac identify --out)")
    p.add_argument("--samples", type=positive_int, default=6, help="uncertainty samples (6)")
    p.add_argument("--seed", type=seed_arg, default=0)
    p.add_argument("--quantile", type=positive_float, default=1.0,
                   help="of the cases' RMS to minimise (1: the worst case)")
    p.add_argument("--duration", type=positive_float, default=4.0, metavar="S",
                   help="each tuning run [s] (4)")
    p.add_argument("--check-duration", type=positive_float, default=10.0, metavar="S",
                   help="the check of shipped and tuned gains on every case [s] (10)")
    p.add_argument("--unknown", type=positive_float, default=0.3,
                   help="relative half-width for a parameter the fit did not identify (0.3)")
    p.add_argument("--out", metavar="FILE.toml", default=None,
                   help="the gains (default: tuned.toml next to --plant)")
    p.set_defaults(func=run)


def prepare(args: argparse.Namespace) -> Path:
    if not 0.0 < args.quantile <= 1.0:
        raise ConfigError("--quantile must be within 0..1")
    load_plant(args.plant)
    name = "tuned.toml" if args.controller == "pid" else f"tuned-{args.controller}.toml"
    return Path(args.out) if args.out else Path(args.plant).with_name(name)


def run(args: argparse.Namespace) -> int:
    out = prepare(args)
    result = tune(args.controller, args.plant, args.samples, args.seed, args.quantile,
                  duration=args.duration, check_duration=args.check_duration,
                  unknown=args.unknown)
    out.write_text(toml_fragment(result, args.plant), encoding="utf-8")
    text = markdown(result)
    out.with_suffix(".md").write_text(text, encoding="utf-8")
    out.with_suffix(".json").write_text(json.dumps(result, indent=1, default=str),
                                        encoding="utf-8")
    png = figure(result, out.with_suffix(".png"))
    print(text)
    print(f"-> {out}, {out.with_suffix('.md')}, {png}, {out.with_suffix('.json')}")
    return 0
