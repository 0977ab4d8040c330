"""The tuning study of docs/tuning.md: every sweep behind its tables, printed as tables.

    .venv/bin/python benchmarks/tune_full_model.py --jobs 2           # all tables (~3.5 min)
    .venv/bin/python benchmarks/tune_full_model.py --only final       # the results table (~25 s)
    .venv/bin/python benchmarks/tune_full_model.py --only pid-margin,rac-grid --jobs 2

Every run is the offline closed loop (bench.offline.run_offline) on the paper sine, 10 s, seed 0,
the shipped defaults (bench/data/default.toml) with the overrides a table names merged over
them, exactly as ``rac simulate --config FILE`` merges a user file.

Metric: RMS of y_true(t) - y_d(t) over the second half (t >= 5 s) [um], with y_d evaluated at
the log's own t. ``bench.report.summary`` compares y_true with the logged y_d column instead;
the two agree unless a predictor horizon ([predictor.<plant>], bench/control_step.py) leads the
logged reference, in which case the logged figure carries a v_d*lead artefact (about 70 um for
a 1 ms lead on this sine). The final table prints both.

A cell marked ``!`` oscillates: the standard deviation of the tick-to-tick change of u over the
second half exceeds 0.2 V (a stable loop shows 0.02-0.12 V, mostly sensor noise; a limit
cycle 0.3-17 V). A loop close to its limit can be poorly damped below that mark: read the
error too.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
import tomllib
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np

from bench.config import BenchConfig, config_from_table, default_toml, merge_tables
from bench.control_step import build_reference
from bench.offline import RunSpec, run_offline
from bench.report import summary

Over = dict[str, Any]

OSC_DU = 0.2  # [V] std of the tick-to-tick change of u above which a run counts as oscillating
HAS_PREDICTOR = "predictor" in tomllib.loads(default_toml())
TRUE_ESTIMATES = {"eta": 2.545e-7, "beta": 1.7e9, "b": 400.0}  # the plant's own values
G_FULL = (6.33e-6, 4.0, 0.0233)  # [rac.full] adaptation gains (a third of the control set)


def config(over: Over | None) -> BenchConfig:
    table = tomllib.loads(default_toml())
    if over:
        table = merge_tables(table, over)
    return config_from_table(table, "tune_full_model")


def predictor(lag: int) -> Over:
    """Override of the full model's predictor horizon (nothing if the tree has no predictor)."""
    return {"predictor": {"full": {"valve_lag_ticks": lag}}} if HAS_PREDICTOR else {}


def rac_k(k: float, big_k: float) -> Over:
    """[rac.full] k and K = k1 + H/eps with the shipped H/eps = 3500/35 = 100."""
    if big_k > 100.0:
        return {"k": k, "k1": big_k - 100.0}
    return {"k": k, "k1": 1.0, "h": (big_k - 1.0) * 35.0}


def merge(*overs: Over) -> Over:
    out: Over = {}
    for o in overs:
        out = merge_tables(out, o)
    return out


def run(job: tuple[str, str, str, Over, int]) -> dict[str, float]:
    """One closed-loop run: (plant, controller, state, overrides, seed) -> metrics."""
    plant, ctrl, state, over, seed = job
    cfg = config(over)
    r = run_offline(cfg, RunSpec(plant=plant, controller=ctrl, state=state, duration=10.0,
                                 seed=seed))
    log = r.log
    t = np.asarray(log["t"], dtype=float)
    yt = np.asarray(log["y_true"], dtype=float)
    ref = build_reference(cfg, None, float(yt[0]))  # as ControlStep: from the start position
    yd = np.array([ref(tk)[0] for tk in t])
    half = t >= 0.5 * (t[0] + t[-1])
    e = (yt - yd)[half]
    u = np.asarray(log["u"], dtype=float)
    s = summary(log, r.truth)
    rms2 = float(np.sqrt(np.mean(e * e))) * 1e6
    uh = u[half] - np.mean(u[half])
    spec = np.abs(np.fft.rfft(uh))
    f = np.fft.rfftfreq(uh.size, cfg.loop.dt)
    band = f > 20.0  # above the reference and its harmonics that matter
    return {
        "rms2": rms2 if math.isfinite(rms2) else math.inf,
        "max2": float(np.max(np.abs(e))) * 1e6,
        "logged_rms2": float(s["rms_error_second_half_um"]),
        "du": float(np.std(np.diff(u[half]))),
        "f_peak": float(f[band][np.argmax(spec[band])]),
        "umax": float(np.max(np.abs(u))),
        "eta": float(s.get("eta_ratio") or math.nan),
        "beta": float(s.get("beta_ratio") or math.nan),
        "b": float(s.get("b_ratio") or math.nan),
    }


class Runner:
    def __init__(self, jobs: int) -> None:
        self.pool = ProcessPoolExecutor(jobs) if jobs > 1 else None
        self.count = 0
        self.t0 = time.perf_counter()

    def map(self, jobs: Sequence[tuple[str, str, str, Over, int]]) -> list[dict[str, float]]:
        self.count += len(jobs)
        if self.pool is None:
            return [run(j) for j in jobs]
        return list(self.pool.map(run, jobs))


def cell(m: dict[str, float], fmt: str = "{:.2f}") -> str:
    return fmt.format(m["rms2"]) + ("!" if m["du"] > OSC_DU else "")


def table(title: str, head: Sequence[str], rows: Iterable[Sequence[Any]]) -> None:
    rows = [[str(c) for c in r] for r in rows]
    w = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(head)]
    print(f"\n{title}\n")
    print("| " + " | ".join(h.ljust(w[i]) for i, h in enumerate(head)) + " |")
    print("|" + "|".join("-" * (x + 2) for x in w) + "|")
    for r in rows:
        print("| " + " | ".join(c.ljust(w[i]) for i, c in enumerate(r)) + " |")
    sys.stdout.flush()


def grid(rn: Runner, title: str, row_name: str, rows: Sequence[tuple[str, Over]],
         cols: Sequence[tuple[str, Over]], plant: str = "full", ctrl: str = "pid",
         state: str = "estimated", fmt: Callable[[dict[str, float]], str] = cell) -> None:
    jobs = [(plant, ctrl, state, merge(ro, co), 0) for _, ro in rows for _, co in cols]
    res = rn.map(jobs)
    n = len(cols)
    table(title, [row_name, *(c for c, _ in cols)],
          [[r, *(fmt(m) for m in res[i * n:(i + 1) * n])] for i, (r, _) in enumerate(rows)])


# -- the sections ----------------------------------------------------------------------------

PRED_COLS = [("predictor on (1 tick)", predictor(1)), ("predictor off", predictor(0))]
OLD_FB = {"kp": 2500.0, "ki": 2.5e4, "ka": 0.0}  # the feedback of the untuned [pid.full]
PLAIN_FF = {"flow_linearise": False, "block_laminar": 0.0, "block_turbulent": 0.0,
            "kff_a": 0.0}


def pid_ff(rn: Runner) -> None:
    b = {"block_laminar": 1.0e9, "block_turbulent": 6.0e13}
    variants: list[tuple[str, dict[str, Any]]] = [
        (f"kff_v {kv:g}, nothing else", {**PLAIN_FF, "kff_v": kv})
        for kv in (24.9, 26.0, 27.0, 28.0, 30.0)
    ]
    variants += [
        ("kff_v 24.9, flow_linearise", {**PLAIN_FF, "kff_v": 24.9, "flow_linearise": True}),
        ("kff_v 24.9, block", {**PLAIN_FF, "kff_v": 24.9, **b}),
        ("kff_v 24.9, flow_linearise + block", {**PLAIN_FF, "kff_v": 24.9,
                                                "flow_linearise": True, **b}),
    ]
    variants += [
        (f"  ... + kff_a {ka:g}", {**PLAIN_FF, "kff_v": 24.9, "flow_linearise": True, **b,
                                   "kff_a": ka})
        for ka in (0.025, 0.0375, 0.05, 0.075)
    ]
    rows = [(name, {"pid": {"full": {**OLD_FB, **v}}}) for name, v in variants]
    grid(rn, "PID, full model, estimated state: feed-forward (kp 2500, ki 2.5e4, ka 0); "
         "second-half RMS [um]", "velocity/acceleration feed-forward", rows, PRED_COLS)


def pid_margin(rn: Runner) -> None:
    kas = (0.0, 0.0025, 0.005, 0.0075, 0.01, 0.0125, 0.02)
    for lag, kff_a, kps in ((1, 0.025, (2500, 5000, 6500, 8000, 10000, 12500)),
                            (0, 0.05, (5000, 8000, 10000, 12500, 15000))):
        if not HAS_PREDICTOR and lag == 1:
            continue
        rows = [(f"{kp:g}", merge(predictor(lag), {"pid": {"full": {
            "kp": float(kp), "ki": 40.0 * kp, "kff_a": kff_a}}})) for kp in kps]
        cols = [(f"ka {ka:g}", {"pid": {"full": {"ka": ka}}}) for ka in kas]
        grid(rn, f"PID, full model, estimated state: kp x ka (ki = 40*kp, kff_a {kff_a:g}), "
             f"predictor {'on' if lag else 'off'}; second-half RMS [um], ! = oscillating",
             "kp [V/m]", rows, cols)


def pid_control(rn: Runner) -> None:
    kas = (0.0, 0.0025, 0.005, 0.01, 0.02, 0.04)
    rows = [(f"{kp:g}", {"pid": {"control": {"kp": float(kp), "ki": 40.0 * kp}}})
            for kp in (2500, 4000, 5000, 10000)]
    cols = [(f"ka {ka:g}", {"pid": {"control": {"ka": ka}}}) for ka in kas]
    grid(rn, "PID, control model, estimated state: kp x ka (ki = 40*kp, flow_linearise, "
         "kff_a 0.0125); second-half RMS [um], ! = oscillating", "kp [V/m]", rows, cols,
         plant="control")
    old = {"kp": 2500.0, "ki": 2.5e4, "ka": 0.0, "kff_a": 0.0, "flow_linearise": False}
    rows = [
        ("untuned (kp 2500, ki 2.5e4, kff_v 24.9)", {"pid": {"control": old}}),
        ("  + flow_linearise", {"pid": {"control": {**old, "flow_linearise": True}}}),
        ("  + kff_a 0.0125", {"pid": {"control": {**old, "flow_linearise": True,
                                                   "kff_a": 0.0125}}}),
        ("shipped [pid.control]", {}),
    ]
    grid(rn, "PID, control model, estimated state: feed-forward; second-half RMS [um]",
         "gains", rows, [("rms", {})], plant="control")


def robust_cols() -> list[tuple[str, Over, int]]:
    return [
        ("nominal plant", {}, 0),
        ("seed 1", {}, 1),
        ("beta 1.0e9", {"plant": {"beta": 1.0e9}}, 0),
        ("valve 120 Hz", {"plant": {"valve": {"natural_frequency_hz": 120.0}}}, 0),
        ("supply 60 bar", {"plant": {"ps_nominal": 60.0e5}}, 0),
        ("block x0.5", {"plant": {"block": {"scale": 0.5}}}, 0),
        ("block x1.5", {"plant": {"block": {"scale": 1.5}}}, 0),
    ]


def robustness(rn: Runner) -> None:
    cols = robust_cols()
    rows: list[tuple[str, str, Over]] = [("PID [pid.full]", "pid", {})]
    if HAS_PREDICTOR:
        rows += [("PID [pid.full], predictor off", "pid", predictor(0)),
                 ("PID [pid.full], predictor off, kff_a 0.05", "pid",
                  merge(predictor(0), {"pid": {"full": {"kff_a": 0.05}}}))]
    rows += [
        ("PID [pid.full] without the block terms", "pid",
         {"pid": {"full": {"block_laminar": 0.0, "block_turbulent": 0.0}}}),
        ("PID kp 8000 ki 3.2e5 ka 0.005", "pid",
         {"pid": {"full": {"kp": 8000.0, "ki": 3.2e5}}}),
        ("PID kp 5000 ki 2e5 ka 0", "pid", {"pid": {"full": {"ka": 0.0}}}),
        ("RAC [rac.full] (k 225, K 200)", "rac", {}),
        ("RAC k 200 K 200", "rac", {"rac": {"full": rac_k(200, 200)}}),
        ("RAC k 225 K 250", "rac", {"rac": {"full": rac_k(225, 250)}}),
        ("RAC k 250 K 250", "rac", {"rac": {"full": rac_k(250, 250)}}),
    ]
    jobs = [("full", c, "estimated", merge(o, co), seed) for _, c, o in rows
            for _, co, seed in cols]
    res = rn.map(jobs)
    n = len(cols)
    table("Robustness, full model, estimated state: plant changes the gains were not tuned "
          "for; second-half RMS [um], ! = oscillating", ["gains", *(c for c, _, _ in cols)],
          [[name, *(cell(m) for m in res[i * n:(i + 1) * n])]
           for i, (name, _, _) in enumerate(rows)])


def rac_grid(rn: Runner) -> None:
    rows = [(f"{k:g}", {}) for k in (150, 200, 225, 250, 275)]
    big = (150, 200, 250, 300, 400)
    jobs = [("full", "rac", "estimated", {"rac": {"full": rac_k(float(r), float(bk))}}, 0)
            for r, _ in rows for bk in big]
    res = rn.map(jobs)
    n = len(big)
    table("RAC, full model, estimated state (predictor as shipped): k x K (K = k1 + H/eps); "
          "second-half RMS [um], ! = oscillating", ["k [rad/s]", *(f"K {b:g}" for b in big)],
          [[r, *(cell(m, "{:.1f}") for m in res[i * n:(i + 1) * n])]
           for i, (r, _) in enumerate(rows)])


def rac_gamma(rn: Runner) -> None:
    scales = (0.0, 0.1, 0.3, 1.0, 3.0, 10.0)
    jobs = [("full", "rac", "estimated", {"rac": {"full": {
        "gamma1": G_FULL[0] * s, "gamma2": G_FULL[1] * s, "gamma3": G_FULL[2] * s}}}, 0)
        for s in scales]
    res = rn.map(jobs)
    table("RAC, full model, estimated state, [rac.full] k and K: adaptation gains x scale "
          "(1 = [rac.full], 3 = [rac.control]); final estimate / true", [
              "Gamma scale", "RMS 2nd half [um]", "eta_hat", "beta_hat", "b_hat"],
          [[f"{s:g}", cell(m, "{:.1f}"), f"{m['eta']:.3f}", f"{m['beta']:.3f}",
            f"{m['b']:.3f}"] for s, m in zip(scales, res, strict=True)])


def rac_limits(rn: Runner) -> None:
    cases = [
        ("full model as shipped", {}),
        ("block x 1e-3 (no block)", {"plant": {"block": {"scale": 1e-3}}}),
        ("valve 1.5 kHz", {"plant": {"valve": {"natural_frequency_hz": 1500.0}}}),
        ("no block, valve 1.5 kHz", {"plant": {"block": {"scale": 1e-3},
                                              "valve": {"natural_frequency_hz": 1500.0}}}),
        ("no dry friction", {"plant": {"friction": {"coulomb": 0.0, "static": 0.0}}}),
    ]
    cols = [
        ("RAC, pred. on", "rac", predictor(1)),
        ("nominal at true thetas, pred. on", "nominal", merge(predictor(1),
                                                              {"initial": TRUE_ESTIMATES})),
        ("RAC, pred. off", "rac", predictor(0)),
        ("nominal at true thetas, pred. off", "nominal", merge(predictor(0),
                                                               {"initial": TRUE_ESTIMATES})),
    ]
    if not HAS_PREDICTOR:
        cols = cols[:2]
    jobs = [("full", c, "estimated", merge(po, co), 0) for _, po in cases for _, c, co in cols]
    res = rn.map(jobs)
    n = len(cols)
    table("What limits the RAC: full model with one effect removed, [rac.full] gains, "
          "estimated state; second-half RMS [um], ! = oscillating",
          ["plant", *(c for c, _, _ in cols)],
          [[name, *(cell(m, "{:.1f}") for m in res[i * n:(i + 1) * n])]
           for i, (name, _) in enumerate(cases)])


def rac_nopred(rn: Runner) -> None:
    if not HAS_PREDICTOR:
        return
    g = G_FULL
    sets = [
        ("k 100, K 100", rac_k(100, 100)),
        ("k 125, K 125", rac_k(125, 125)),
        ("k 150, K 75", rac_k(150, 75)),
        ("k 150, K 150 (old [rac.full])", rac_k(150, 150)),
        ("k 150, K 150, Gamma x 0.1", {**rac_k(150, 150), "gamma1": g[0] * 0.1,
                                       "gamma2": g[1] * 0.1, "gamma3": g[2] * 0.1}),
        ("k 150, K 150, adapt off", {**rac_k(150, 150), "adapt": False}),
        ("k 150, K 150, robust sat", {**rac_k(150, 150), "robust": "sat"}),
        ("k 200, K 200", rac_k(200, 200)),
        ("k 225, K 200 ([rac.full])", rac_k(225, 200)),
    ]
    est = [("disturbance_psd 100 (shipped)", {}),
           ("disturbance_psd 1", {"estimator": {"disturbance_psd": 1.0}}),
           ("disturbance_psd 1e4", {"estimator": {"disturbance_psd": 1.0e4}})]
    jobs = []
    for _, s in sets:
        jobs.append(("full", "rac", "full", merge(predictor(0), {"rac": {"full": s}}), 0))
        jobs += [("full", "rac", "estimated", merge(predictor(0), {"rac": {"full": s}}, eo), 0)
                 for _, eo in est]
    res = rn.map(jobs)
    n = 1 + len(est)
    table("RAC, full model, predictor OFF: second-half RMS [um], ! = oscillating",
          ["[rac.full]", "full state", *(f"estimated, {e}" for e, _ in est)],
          [[name, *(cell(m, "{:.0f}") for m in res[i * n:(i + 1) * n])]
           for i, (name, _) in enumerate(sets)])


def estimator(rn: Runner) -> None:
    psds = (1.0, 10.0, 100.0, 1000.0, 1.0e4)
    qas = (1e-4, 1e-2)
    cols = [(f"{plant}, accel_psd {qa:g}", plant, qa) for qa in qas for plant in
            ("control", "full")]
    jobs = [(plant, "rac", "estimated", {"estimator": {"disturbance_psd": psd,
                                                        "accel_psd": qa}}, 0)
            for psd in psds for _, plant, qa in cols]
    res = rn.map(jobs)
    n = len(cols)
    table("Estimator (shared by both plants): RAC, estimated state; second-half RMS [um], "
          "! = oscillating", ["disturbance_psd", *(c for c, _, _ in cols)],
          [[f"{p:g}", *(cell(m) for m in res[i * n:(i + 1) * n])]
           for i, p in enumerate(psds)])


def final(rn: Runner) -> None:
    rows = [(plant, ctrl, state) for plant in ("control", "full")
            for ctrl in ("rac", "nominal", "pid") for state in ("full", "estimated")]
    res = rn.map([(p, c, s, {}, 0) for p, c, s in rows])
    table("Results with the shipped defaults (paper sine, 10 s, seed 0, estimates 40% off)", [
        "plant", "controller", "state", "RMS 2nd half [um]", "max 2nd half [um]",
        "summary's RMS 2nd half [um]", "max abs(u) [V]", "eta_hat/eta"],
        [[p, c, s, cell(m), f"{m['max2']:.1f}", f"{m['logged_rms2']:.2f}", f"{m['umax']:.2f}",
          "" if math.isnan(m["eta"]) or c == "pid" else f"{m['eta']:.4f}"]
         for (p, c, s), m in zip(rows, res, strict=True)])


def onsets(rn: Runner) -> None:
    """Runs just past a stability limit: which mode goes unstable (the u spectrum's peak)."""
    cases: list[tuple[str, str, str, Over]] = [
        ("PID full, kp 12500, ka 0, pred. off", "full", "pid",
         merge(predictor(0), {"pid": {"full": {"kp": 12500.0, "ki": 5e5, "ka": 0.0,
                                               "kff_a": 0.05}}})),
        ("PID full, kp 5000, ka 0.0125, pred. off", "full", "pid",
         merge(predictor(0), {"pid": {"full": {"ka": 0.0125, "kff_a": 0.05}}})),
        ("PID full, kp 6500, ka 0, pred. on", "full", "pid",
         {"pid": {"full": {"kp": 6500.0, "ki": 2.6e5, "ka": 0.0}}}),
        ("PID full, kp 10000, ka 0.005, pred. on", "full", "pid",
         {"pid": {"full": {"kp": 10000.0, "ki": 4e5}}}),
        ("PID control, kp 4000, ka 0", "control", "pid",
         {"pid": {"control": {"kp": 4000.0, "ki": 1.6e5, "ka": 0.0}}}),
        ("PID control, kp 10000, ka 0.005", "control", "pid",
         {"pid": {"control": {"kp": 10000.0, "ki": 4e5, "ka": 0.005}}}),
        ("RAC full, k 275, K 300", "full", "rac", {"rac": {"full": rac_k(275, 300)}}),
        ("RAC full, k 250, K 400", "full", "rac", {"rac": {"full": rac_k(250, 400)}}),
        ("RAC full, k 150, K 150, pred. off", "full", "rac",
         merge(predictor(0), {"rac": {"full": rac_k(150, 150)}})),
        ("RAC full, [rac.full], pred. off", "full", "rac", predictor(0)),
    ]
    res = rn.map([(p, c, "estimated", o, 0) for _, p, c, o in cases])
    table("Past the stability limits (estimated state): the oscillating mode", [
        "case", "RMS 2nd half [um]", "std du [V]", "max abs(u) [V]", "u spectrum peak [Hz]"],
        [[name, f"{m['rms2']:.1f}", f"{m['du']:.3f}", f"{m['umax']:.2f}", f"{m['f_peak']:.0f}"]
         for (name, *_), m in zip(cases, res, strict=True)])


SECTIONS: dict[str, Callable[[Runner], None]] = {
    "onsets": onsets,
    "final": final,
    "pid-ff": pid_ff,
    "pid-margin": pid_margin,
    "pid-control": pid_control,
    "rac-grid": rac_grid,
    "rac-gamma": rac_gamma,
    "rac-limits": rac_limits,
    "rac-nopred": rac_nopred,
    "estimator": estimator,
    "robustness": robustness,
}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", default=",".join(SECTIONS),
                    help=f"comma-separated sections of {', '.join(SECTIONS)}")
    ap.add_argument("--jobs", type=int, default=1, choices=(1, 2),
                    help="simulations in parallel (the machine is shared: at most 2)")
    args = ap.parse_args(argv)
    names = [s.strip() for s in args.only.split(",") if s.strip()]
    unknown = [s for s in names if s not in SECTIONS]
    if unknown:
        ap.error(f"unknown section(s) {unknown}; expected {list(SECTIONS)}")
    rn = Runner(args.jobs)
    print(f"predictor in the config: {'yes' if HAS_PREDICTOR else 'no'}", flush=True)
    for name in names:
        SECTIONS[name](rn)
    print(f"\n{rn.count} runs in {time.perf_counter() - rn.t0:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
