"""`rac tune`: a controller's gains chosen over the identified plant's remaining uncertainty.

The plant is an identified fragment (``rac identify``'s TOML: its ``[plant]``) and, when it
lies next to it, the fit's report (``identified.json``): each fitted parameter's relative
standard deviation. The uncertainty box: +-``sigmas`` standard deviations of a parameter the
fit called identifiable (at least ``floor``), +-``unknown`` for one it did not. The cases are
the identified plant itself and ``samples`` Latin-hypercube draws from the box (seeded,
log-uniform per parameter); the tuner is ``bench.robustness.tune_cases`` (a coordinate
search over the controller's ``KNOBS``: the PID's kp, ki, ka, kff_a and block; the ARC's k1,
ki and k3; the RAC's k, k1 and its adaptation gains together), judged by the ``quantile`` (1:
worst case) of the cases' second-half RMS. The starting gains are the config's (shipped) set
for the plant, read at run time.
"""

from __future__ import annotations

import json
import math
import random
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bench.config import merge_tables
from bench.errors import ConfigError
from bench.robustness import KNOBS, Case, Table, config_for, gain_set, run_one, tune_cases
from bench.sweep import load_spec, nested
from sim_bus.params import ParamError, PlantParams

TUNABLE = tuple(KNOBS)


@dataclass(frozen=True)
class Box:
    """Per fitted parameter: (value, relative half-width of the box)."""

    ranges: dict[str, tuple[float, float]]


def load_plant(path: str | Path) -> Table:
    """The ``[plant]`` table of a fragment (checked: every key a plant parameter)."""
    p = Path(path)
    plant = load_spec(p).get("plant", {})
    try:
        PlantParams.from_dict(plant)
    except (ParamError, TypeError) as exc:
        raise ConfigError(f"{p}: [plant]: {exc}") from None
    return plant


def uncertainty(plant_file: str | Path, sigmas: float = 2.0, floor: float = 0.02,
                unknown: float = 0.3) -> Box:
    """The box around the identified values (module docstring); without the fit's json,
    every parameter the fragment sets gets +-``floor`` and nothing else varies."""
    plant = PlantParams.from_dict(load_plant(plant_file))
    report = Path(plant_file).with_suffix(".json")
    ranges: dict[str, tuple[float, float]] = {}
    if report.is_file():
        try:
            fitted = json.loads(report.read_text(encoding="utf-8"))["parameters"]
        except (OSError, ValueError, KeyError) as exc:
            raise ConfigError(f"{report}: not a `rac identify` report: {exc}") from None
        ident = set(json.loads(report.read_text(encoding="utf-8")).get("identifiable", []))
        for name, entry in fitted.items():
            std = entry.get("rel_std")
            half = (max(floor, sigmas * std) if name in ident and std is not None
                    else unknown)
            ranges[name] = (plant.get(name), half)
    else:
        for name in _leaves(load_plant(plant_file)):
            ranges[name] = (plant.get(name), floor)
    return Box(ranges)


def _leaves(table: Table, prefix: str = "") -> list[str]:
    out = []
    for k, v in table.items():
        if isinstance(v, dict):
            out += _leaves(v, f"{prefix}{k}.")
        else:
            out.append(prefix + k)
    return out


def cases(plant_file: str | Path, box: Box, samples: int = 6, seed: int = 0,
          trajectory: str | None = None) -> list[Case]:
    """The identified plant and ``samples`` Latin-hypercube draws from the box."""
    plant = load_plant(plant_file)
    out = [Case("identified", "the identified plant", {"plant": plant}, trajectory=trajectory)]
    rng = random.Random(seed)
    names = sorted(box.ranges)
    strata = {n: rng.sample(range(samples), samples) for n in names}
    for i in range(samples):
        over: Table = dict(plant)
        what = []
        for n in names:
            value, half = box.ranges[n]
            u = (strata[n][i] + rng.random()) / samples  # one draw per stratum
            x = value * math.exp((2.0 * u - 1.0) * math.log1p(half))
            over = merge_tables(over, nested(n, x))
            what.append(f"{n}={x:.4g}")
        out.append(Case(f"sample {i + 1}", ", ".join(what), {"plant": over},
                        trajectory=trajectory))
    return out


def tune(controller: str, plant_file: str | Path, samples: int = 6, seed: int = 0,
         quantile: float = 1.0, latency: float = 0.0, duration: float = 4.0,
         check_duration: float = 10.0, trajectory: str | None = None,
         **box_kw: Any) -> dict[str, Any]:
    """Tune, then check the tuned and the shipped gains on every case (longer runs)."""
    if controller not in TUNABLE:
        raise ConfigError(f"rac tune: --controller {controller}: one of {', '.join(TUNABLE)}")
    box = uncertainty(plant_file, **box_kw)
    cs = cases(plant_file, box, samples, seed, trajectory)
    over, cost, history = tune_cases(controller, cs, latency, duration, quantile)
    check = {c.name: {"shipped": run_one(c, controller, latency, check_duration)["rms_um"],
                      "tuned": run_one(c, controller, latency, check_duration, over)["rms_um"]}
             for c in cs}
    # the short tuning runs need not stand for the longer check: keep the better of the two
    # there (as `rac robustness`'s pid-tuned does), the shipped set written out in full
    kept = ("tuned" if _quantile(check, "tuned", quantile) <= _quantile(check, "shipped", quantile)
            else "shipped")
    gains = over if kept == "tuned" else _shipped_table(controller, cs[0], latency, over)
    return {"controller": controller, "gains": gains, "kept": kept, "searched": over,
            "tuning_cost_um": cost,
            "shipped_cost_um": history[0][2], "history": history,
            "cases": [(c.name, c.what) for c in cs], "check": check,
            "box": {n: list(r) for n, r in box.ranges.items()},
            "quantile": quantile, "latency_s": latency, "duration_s": duration,
            "check_duration_s": check_duration}


def toml_fragment(result: dict[str, Any], source: str) -> str:
    """The tuned gains as a ``--config`` fragment, with the figures that justify them."""
    lines = [f"# rac tune --controller {result.get('controller', 'pid')} on {source}: quantile "
             f"{result['quantile']:g} of the second-half RMS over {len(result['cases'])} plant "
             "cases",
             f"# tuning runs ({result.get('duration_s', 0):g} s) [um]: shipped "
             f"{result.get('shipped_cost_um', math.nan):.3g}, tuned "
             f"{result['tuning_cost_um']:.3g}",
             f"# worst case of the check runs ({result.get('check_duration_s', 0):g} s) [um]: "
             f"shipped {_worst(result, 'shipped'):.3g}, tuned {_worst(result, 'tuned'):.3g}",
             f"# kept: {result.get('kept', 'tuned')}"
             + (" (the tuned set lost on the check runs: these are the config's gains)"
                if result.get("kept") == "shipped" else ""), ""]
    for ctrl, sets in result["gains"].items():
        for name, gains in sets.items():
            lines.append(f"[{ctrl}.{name}]")
            lines += [f"{k} = {v:.6g}" for k, v in gains.items()]
            lines.append("")
    return "\n".join(lines)


def _quantile(check: dict[str, dict[str, float]], which: str, q: float) -> float:
    import numpy as np

    return float(np.quantile([v[which] for v in check.values()], q))


def _shipped_table(controller: str, case: Case, latency: float, like: Table) -> Table:
    """The config's gains for the fields of ``like`` (the search's table)."""
    (name, fields), = like[controller].items()
    shipped = getattr(config_for(case.over), controller)[gain_set(case, controller, latency)]
    return {controller: {name: {f: float(getattr(shipped, f)) for f in fields}}}


def _worst(result: dict[str, Any], which: str) -> float:
    return max(v[which] for v in result["check"].values())


def markdown(result: dict[str, Any]) -> str:
    lines = ["| case | shipped [um] | tuned [um] | plant |", "|---|---|---|---|"]
    for name, what in result["cases"]:
        c = result["check"][name]
        lines.append(f"| {name} | {c['shipped']:.3g} | {c['tuned']:.3g} | {what} |")
    lines.append("")
    lines.append(f"Worst case: shipped {_worst(result, 'shipped'):.3g} um, tuned "
                 f"{_worst(result, 'tuned'):.3g} um (second-half RMS of y_true - y_d); kept: "
                 f"{result.get('kept', 'tuned')}.")
    return "\n".join(lines) + "\n"


def figure(result: dict[str, Any], path: str | Path) -> Path:
    """What justifies the gains: each case's second-half RMS with the shipped and the tuned
    gains (the check runs), and the search's cost at each trial (the tuning runs)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    names = [n for n, _ in result["cases"]]
    fig, (ax, ax_h) = plt.subplots(1, 2, figsize=(11, 4),
                                   gridspec_kw={"width_ratios": [max(2, len(names)), 3]})
    x = np.arange(len(names))
    for i, which in enumerate(("shipped", "tuned")):
        vals = [result["check"][n][which] for n in names]
        ax.bar(x + (i - 0.5) * 0.4, [v if math.isfinite(v) else 1e4 for v in vals], 0.4,
               label=which)
    ax.set_xticks(x, names, rotation=30, ha="right", fontsize=8)
    ax.set_yscale("log")
    ax.set_ylabel("2nd-half RMS [um]")
    ax.set_title(f"{result.get('controller', 'pid')}: check runs "
                 f"({result.get('check_duration_s', 0):g} s), kept: "
                 f"{result.get('kept', 'tuned')}", loc="left")
    ax.grid(axis="y", which="both", alpha=0.3)
    ax.legend(fontsize=8)
    hist = result.get("history", [])
    costs = [c if math.isfinite(c) else np.nan for _, _, c in hist]
    ax_h.plot(range(len(costs)), costs, "o-", ms=3, lw=0.8)
    ax_h.plot(range(len(costs)), np.fmin.accumulate(np.nan_to_num(costs, nan=np.inf)), "k--",
              lw=0.8, label="best so far")
    for i, (knob, factor, _) in enumerate(hist):
        ax_h.annotate(f"{knob} x{factor:.3g}", (i, costs[i]), fontsize=6, rotation=60,
                      xytext=(2, 4), textcoords="offset points")
    ax_h.set_yscale("log")
    ax_h.set_xlabel("trial")
    ax_h.set_ylabel(f"quantile {result['quantile']:g} of the RMS [um]")
    ax_h.set_title(f"search ({result.get('duration_s', 0):g} s tuning runs)", loc="left")
    ax_h.grid(alpha=0.3)
    ax_h.legend(fontsize=8)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
