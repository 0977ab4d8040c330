"""The robustness suite: every controller on a table of plant cases, in virtual time.

Each case changes only the plant (``[plant]``, mid-run ``--change`` steps, or the reference):
every controller keeps the data sheet as its prior. Each (case, controller, latency) is one
offline run (``bench.offline.run_offline``, 10 s, seed 0, estimated state); the figure of merit
is the second-half RMS of y_true - y_d. ``pid-tuned`` is the shipped PID re-tuned on that very
plant and latency by a coordinate search (``tune_pid``) on shorter runs, or the shipped PID where
that does better over the whole run (``pick_tuned``): the best PID a user could tune there.
A latency is when each command acts after its sample (``valve_policy="on-arrival"``): 0, the
timing model's 0.505 ms and one tick by default.
The ARC runs with its gains' ``latency_s`` set to the run's latency (gains say what they were
tuned for); the RAC and the PID with their shipped sets: for the plant at latency 0, the
``bench`` set (tuned for one tick) otherwise. `rac robustness` is the command.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bench.config import BenchConfig, config_from_table, default_table, merge_tables
from bench.offline import RunSpec, run_offline
from sim_bus.diverged import PlantDiverged

CONTROLLERS = ("arc", "pid", "pid-tuned", "rac")
Table = dict[str, Any]


@dataclass(frozen=True)
class Case:
    """One plant case: config overrides, mid-run changes, the plant model and the reference."""

    name: str
    what: str
    over: Table = field(default_factory=dict)
    changes: tuple[tuple[float, str, float], ...] = ()
    plant: str = "full"
    trajectory: str | None = None


def _plant(**kw: Any) -> Table:
    return {"plant": kw}


MOVES = [[0.04, 1.0, 0.5], [-0.04, 1.5, 0.5], [0.0, 0.8, 1.0], [0.06, 1.2, 0.7],
         [-0.02, 1.0, 0.9], [0.02, 0.6, 1.3]]

CASES: tuple[Case, ...] = (
    Case("nominal", "the full plant as the data sheet says"),
    Case("beta -30 %", "bulk modulus 1.19 GPa", _plant(beta=1.19e9)),
    Case("beta +30 %", "bulk modulus 2.21 GPa", _plant(beta=2.21e9)),
    Case("supply 50 bar", "pump setting 50 bar (measured)", _plant(ps_nominal=50e5)),
    Case("supply 100 bar", "pump setting 100 bar (measured)", _plant(ps_nominal=100e5)),
    Case("friction -30 %", "Coulomb 21 N, static 31.5 N",
         _plant(friction={"coulomb": 21.0, "static": 31.5})),
    Case("friction +30 %", "Coulomb 39 N, static 58.5 N",
         _plant(friction={"coulomb": 39.0, "static": 58.5})),
    Case("friction x2", "Coulomb 60 N, static 90 N",
         _plant(friction={"coulomb": 60.0, "static": 90.0})),
    Case("static -30 %", "static 31.5 N, Coulomb 30 N (the data sheet's Fs/Fc 1.5)",
         _plant(friction={"static": 31.5})),
    Case("static +30 %", "static 58.5 N, Coulomb 30 N", _plant(friction={"static": 58.5})),
    Case("Stribeck 2x", "Stribeck velocity 10 mm/s (data sheet 5)",
         _plant(friction={"stribeck_velocity": 10.0e-3})),
    Case("viscous -30 %", "b = 280 N*s/m", _plant(b=280.0)),
    Case("viscous +30 %", "b = 520 N*s/m", _plant(b=520.0)),
    Case("valve 100 Hz", "spool natural frequency 100 Hz",
         _plant(valve={"natural_frequency_hz": 100.0})),
    Case("valve 300 Hz", "spool natural frequency 300 Hz",
         _plant(valve={"natural_frequency_hz": 300.0})),
    Case("mass -30 %", "moving mass 11.9 kg", _plant(mass=11.9)),
    Case("mass +30 %", "moving mass 22.1 kg", _plant(mass=22.1)),
    Case("block 0.5x", "block resistance half the data sheet", _plant(block={"scale": 0.5})),
    Case("block 2x", "block resistance twice the data sheet", _plant(block={"scale": 2.0})),
    Case("tank 3 bar", "reservoir at 3 bar (measured)", _plant(pt_nominal=3e5)),
    Case("tank line 3x", "return line resistance 6e8 Pa*s/m^3",
         _plant(tank_line={"resistance": 6e8})),
    Case("air at 5 s", "beta 1.7 -> 0.85 GPa at t = 5 s", changes=((5.0, "beta", 0.85e9),)),
    Case("supply drop at 5 s", "pump setting 70 -> 50 bar at t = 5 s",
         changes=((5.0, "ps_nominal", 50e5),)),
    Case("control model", "the paper's eq. (1)-(4) plant: ideal valve, no block",
         plant="control"),
    Case("multisine", "multisine 0.5-16 Hz (|y| 50 mm, |v| 0.1 m/s, |a| 3 m/s^2)",
         trajectory="multisine"),
    Case("moves", "six point-to-point moves with dwells, up to 80 mm",
         {"reference": {"params": {"point-to-point": {"moves": MOVES}}}},
         trajectory="point-to-point"),
    Case("fast sine", "0.01*sin(18 t): 0.18 m/s, about 7 V of the valve's 10",
         {"reference": {"params": {"paper-sine": {"omega": 18.0}}}}),
)


def case_by_name(name: str) -> Case:
    for c in CASES:
        if c.name == name:
            return c
    raise KeyError(f"unknown case {name!r}; one of: {', '.join(c.name for c in CASES)}")


def config_for(over: Table) -> BenchConfig:
    return config_from_table(merge_tables(default_table(), over), "robustness")


@dataclass(frozen=True)
class Job:
    case: Case
    controller: str
    latency: float
    duration: float = 10.0


def _truth(cfg: BenchConfig, case: Case) -> dict[str, float]:
    """The plant's values at the end of the run (after the case's changes)."""
    p = cfg.plant
    for _, name, value in case.changes:
        p = p.with_value(name, value)
    ideal = case.plant == "control"
    return {
        "eta": p.eta,
        "block": 0.0 if ideal else p.block.scale,
        "fc": p.friction.coulomb,
        "lag": 0.0 if ideal else 2.0 * p.valve.damping / (2.0 * math.pi
                                                           * p.valve.natural_frequency_hz),
    }


def gain_set(case: Case, controller: str, latency: float) -> str:
    """The gains a controller runs with: its set for the plant, and for the RAC and the PID at
    a latency their ``bench`` set (tuned for one tick); the ARC's set is told the latency."""
    if case.plant == "control":
        return "control"
    return "bench" if latency > 0.0 and controller in ("rac", "pid") else "full"


def run_one(case: Case, controller: str, latency: float, duration: float = 10.0,
            extra: Table | None = None, seed: int = 0, state: str = "estimated",
            ) -> dict[str, Any]:
    """One closed-loop run: second-half RMS and max error [um], max |u| [V], estimates.
    seed: the sensor noise's; state: the controller's (bench.offline.STATE_MODES)."""
    over = merge_tables(case.over, extra or {})
    gains = gain_set(case, controller, latency)
    if controller == "arc":
        over = merge_tables(over, {"arc": {gains: {"latency_s": latency}}})
    cfg = config_for(over)
    spec = RunSpec(plant=case.plant, controller=controller, trajectory=case.trajectory,
                   duration=duration, changes=case.changes, latency=latency, gains=gains,
                   valve_policy="on-arrival",  # each command acts `latency` after its sample
                   seed=seed, state=state)
    try:
        res = run_offline(cfg, spec, lean=True)  # y_true, y_d and u are all it reads
    except (PlantDiverged, ArithmeticError, ValueError) as exc:  # diverged: the case is lost
        return {"rms_um": math.inf, "max_um": math.inf, "max_u": math.nan, "error": str(exc)}
    log = res.log.to_log()
    t = log["t"]
    half = t >= 0.5 * duration
    e = log["y_true"][half] - log["y_d"][half]
    out: dict[str, Any] = {
        "rms_um": float(np.sqrt(np.mean(e * e))) * 1e6,
        "max_um": float(np.max(np.abs(e))) * 1e6,
        "max_u": float(np.max(np.abs(log["u"]))),
    }
    if not math.isfinite(out["rms_um"]):
        out["rms_um"] = math.inf
    if controller == "arc":
        truth = _truth(cfg, case)
        out["estimates"] = {
            "eta": (float(log["eta_hat"][-1]), truth["eta"]),
            "block": (float(log["block_hat"][-1]), truth["block"]),
            "fc": (float(log["fc_hat"][-1]), truth["fc"]),
            "lag": (float(log["lag_hat"][-1]), truth["lag"]),
        }
        out["report"] = res.extra["controller_report"]
    return out


#: The PID gains the tuner searches (multiplied), in the order it visits them.
TUNED = ("kp", "ki", "ka", "kff_a", "block")
SWEEPS = ((0.5, 2.0), (0.7, 1.4))  # multipliers per sweep: coarse, then fine
#: Per controller, the knobs the tuner multiplies, in the order it visits them, and the
#: fields of its gain set each one scales (one factor for several: they move together).
#: PID: loop gain, integral, acceleration feedback, the valve-lag feed-forward and the block
#: resistances the feed-forward subtracts. ARC: the velocity-error filter H(s)'s k1 and ki
#: and the pressure loop's k3. RAC: the error dynamics' pole k (eq. (11)), the proportional
#: robust gain k1 and the adaptation gains Gamma (eq. (17)) scaled together.
KNOBS: dict[str, dict[str, tuple[str, ...]]] = {
    "pid": {"kp": ("kp",), "ki": ("ki",), "ka": ("ka",), "kff_a": ("kff_a",),
            "block": ("block_laminar", "block_turbulent")},
    "arc": {"k1": ("k1",), "ki": ("ki",), "k3": ("k3",)},
    "rac": {"k": ("k",), "k1": ("k1",), "gamma": ("gamma1", "gamma2", "gamma3")},
}


def tune_pid(case: Case, latency: float, duration: float = 4.0) -> tuple[Table, float]:
    """The shipped PID re-tuned on the case: coordinate-search sweeps over TUNED (each gain
    multiplied by a sweep's steps, the best kept), judged by the second-half RMS of a
    shorter run.
    "block" scales the block resistances the feed-forward subtracts (a user can tune that
    too). Returns the override table and the RMS it reached in the tuning run [um]; the
    caller (``pick_tuned``) checks it against the shipped gains on the whole run."""
    return tune_pid_cases((case,), latency, duration)


def tune_pid_cases(cases: Sequence[Case], latency: float, duration: float = 4.0,
                   quantile: float = 1.0, base: Table | None = None,
                   ) -> tuple[Table, float]:
    """``tune_pid`` over several plant cases at once (`rac tune`): the cost of a gain set is
    the ``quantile`` (1: the worst case) of the cases' second-half RMS. base: the PID gains
    to start from (an override table like the result; None: the shipped set)."""
    over, cost, _ = tune_cases("pid", cases, latency, duration, quantile, base)
    return over, cost


def tune_cases(controller: str, cases: Sequence[Case], latency: float, duration: float = 4.0,
               quantile: float = 1.0, base: Table | None = None,
               ) -> tuple[Table, float, list[tuple[str, float, float]]]:
    """The coordinate search of ``tune_pid`` for any controller of KNOBS: each knob's factor
    multiplied by a sweep's steps (SWEEPS), the best kept; a knob whose fields are all 0 in
    the starting set is left alone. The cost of a gain set is the ``quantile`` of the cases'
    second-half RMS over ``duration``; the shipped set (or ``base``) is the start, so the
    result never costs more than it on these runs. Returns the override table (every knob's
    fields), its cost [um] and the search's history (knob, factor, cost), the start first."""
    knobs = KNOBS[controller]
    gains = gain_set(cases[0], controller, latency)
    # a mid-run change is tuned for too: the tuning run goes 3 s past the last one
    duration = max([duration, *(t + 3.0 for c in cases for t, _, _ in c.changes)])
    shipped = getattr(config_for(merge_tables(cases[0].over, base or {})), controller)[gains]
    start = {f: float(getattr(shipped, f)) for fields in knobs.values() for f in fields}
    factors = dict.fromkeys(knobs, 1.0)

    def table(fs: dict[str, float]) -> Table:
        return {controller: {gains: {f: start[f] * fs[k] for k, fields in knobs.items()
                                     for f in fields}}}

    def cost(fs: dict[str, float]) -> float:
        rms = [run_one(c, controller, latency, duration, table(fs))["rms_um"] for c in cases]
        return float(np.quantile(rms, quantile)) if len(rms) > 1 else rms[0]

    best = cost(factors)
    history = [("start", 1.0, best)]
    for steps in SWEEPS:
        for name, fields in knobs.items():
            if all(start[f] == 0.0 for f in fields):
                continue
            first = factors[name]
            for step in steps:
                trial = dict(factors, **{name: first * step})
                c = cost(trial)
                history.append((name, first * step, c))
                if c < best:
                    best, factors = c, trial
    return table(factors), best, history


def pick_tuned(case: Case, latency: float, duration: float) -> dict[str, Any]:
    """``pid-tuned``: the tuner's gains, or the shipped ones where those do better over the
    whole run (a short tuning run need not stand for it: a reference with dwells, a slow
    drift); a user keeps the better of the two."""
    over, tuned_rms = tune_pid(case, latency)
    out = run_one(case, "pid", latency, duration, over)
    shipped = run_one(case, "pid", latency, duration)
    if shipped["rms_um"] <= out["rms_um"]:
        out = shipped
        out["tuned"] = "shipped"
    else:
        out["tuned"] = over["pid"]
    out["tuning_rms_um"] = tuned_rms
    return out


def _job(job: Job) -> tuple[Job, dict[str, Any]]:
    if job.controller == "pid-tuned":
        return job, pick_tuned(job.case, job.latency, job.duration)
    return job, run_one(job.case, job.controller, job.latency, job.duration)


def run_suite(cases: Sequence[Case], controllers: Sequence[str], latencies: Sequence[float],
              jobs: int = 2, duration: float = 10.0,
              progress: Callable[[Job, dict[str, Any]], None] | None = None,
              ) -> dict[tuple[str, str, float], dict[str, Any]]:
    """Every (case, controller, latency), ``jobs`` processes at a time."""
    todo = [Job(c, k, lat, duration) for lat in latencies for c in cases for k in controllers]
    # the tuner's jobs are the long ones: start them first
    todo.sort(key=lambda j: j.controller != "pid-tuned")
    results: dict[tuple[str, str, float], dict[str, Any]] = {}

    def done(job: Job, out: dict[str, Any]) -> None:
        results[(job.case.name, job.controller, job.latency)] = out
        if progress is not None:
            progress(job, out)

    if jobs <= 1:
        for j in todo:
            done(*_job(j))
    else:
        with ProcessPoolExecutor(jobs) as ex:
            for j, out in ex.map(_job, todo):
                done(j, out)
    return results


def _fmt(x: float) -> str:
    if not math.isfinite(x):
        return "diverged"
    return f"{x:.3g}" if x < 1000 else f"{x:.0f}"


def _est(pair: tuple[float, float], scale: float = 1.0, digits: int = 3) -> str:
    hat, true = pair
    return f"{hat * scale:.{digits}g}/{true * scale:.{digits}g}"


def markdown(results: dict[tuple[str, str, float], dict[str, Any]], cases: Sequence[Case],
             controllers: Sequence[str], latencies: Iterable[float]) -> str:
    """One table per latency: RMS per controller, ratios, the ARC's max error, max |u| and
    its final estimates against the plant's (eta [1e-7], block scale, Fc [N], lag [ms])."""
    lines: list[str] = []
    for lat in latencies:
        lines.append(f"### Latency {lat * 1e3:.3g} ms (second-half RMS [um], 10 s)")
        lines.append("")
        head = ["case", *controllers]
        if "arc" in controllers and "pid" in controllers:
            head.append("arc/pid")
        if "arc" in controllers and "pid-tuned" in controllers:
            head.append("arc/tuned")
        if "arc" in controllers:
            head += ["arc max [um]", "arc max abs(u) [V]", "eta [1e-7]", "block", "Fc [N]",
                     "lag [ms]"]
        lines.append("| " + " | ".join(head) + " |")
        lines.append("|" + "---|" * len(head))
        for c in cases:
            row = [c.name]
            rms = {k: results[(c.name, k, lat)]["rms_um"] for k in controllers}
            row += [_fmt(rms[k]) for k in controllers]
            if "arc" in controllers and "pid" in controllers:
                row.append(f"{rms['arc'] / rms['pid']:.2f}")
            if "arc" in controllers and "pid-tuned" in controllers:
                row.append(f"{rms['arc'] / rms['pid-tuned']:.2f}")
            if "arc" in controllers:
                a = results[(c.name, "arc", lat)]
                row += [_fmt(a["max_um"]), f"{a['max_u']:.2f}"]
                est = a.get("estimates")
                if est:
                    row += [_est(est["eta"], 1e7), _est(est["block"], 1.0, 2),
                            _est(est["fc"], 1.0, 3), _est(est["lag"], 1e3, 2)]
                else:
                    row += ["", "", "", ""]
            lines.append("| " + " | ".join(row) + " |")
        lines.append("")
    return "\n".join(lines)


def target_misses(results: dict[tuple[str, str, float], dict[str, Any]],
                  cases: Sequence[Case], latency: float) -> list[str]:
    """Where the ARC misses docs/controller.md's targets at this latency (empty: none)."""
    out: list[str] = []
    for c in cases:
        a = results.get((c.name, "arc", latency))
        p = results.get((c.name, "pid", latency))
        t = results.get((c.name, "pid-tuned", latency))
        if a is None:
            continue
        limit = 0.6 if c.name == "nominal" else 2.0
        if a["rms_um"] > limit:
            out.append(f"{c.name}: arc {_fmt(a['rms_um'])} um > {limit} um")
        if p is not None and a["rms_um"] > 0.5 * p["rms_um"]:
            out.append(f"{c.name}: arc {_fmt(a['rms_um'])} um > 0.5 x pid {_fmt(p['rms_um'])}")
        if t is not None and a["rms_um"] > t["rms_um"]:
            out.append(f"{c.name}: arc {_fmt(a['rms_um'])} um > pid-tuned {_fmt(t['rms_um'])}")
    return out


def figure(results: dict[tuple[str, str, float], dict[str, Any]], cases: Sequence[Case],
           controllers: Sequence[str], latencies: Sequence[float], path: str) -> None:
    """Grouped bars of the second-half RMS (log scale), one panel per latency."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(latencies), 1, figsize=(13, 3.6 * len(latencies)),
                             squeeze=False)
    x = np.arange(len(cases))
    w = 0.8 / len(controllers)
    for ax, lat in zip(axes[:, 0], latencies, strict=True):
        for i, k in enumerate(controllers):
            vals = [results[(c.name, k, lat)]["rms_um"] for c in cases]
            vals = [v if math.isfinite(v) else 1e4 for v in vals]
            ax.bar(x + (i - (len(controllers) - 1) / 2) * w, vals, w, label=k)
        ax.set_yscale("log")
        ax.set_ylabel("2nd-half RMS [um]")
        ax.set_title(f"latency {lat * 1e3:.3g} ms")
        ax.set_xticks(x, [c.name for c in cases], rotation=35, ha="right", fontsize=8)
        ax.grid(axis="y", which="both", alpha=0.3)
        ax.legend(fontsize=8, ncol=len(controllers))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
