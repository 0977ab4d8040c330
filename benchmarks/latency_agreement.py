"""Does an offline run at the measured latency predict the real-time run? (A benchmark, not a test.)

    .venv/bin/python benchmarks/latency_agreement.py [--controller pid] [--runs 5] [--duration 10]

Each run: `rac demo --plant full` (real time, simulator and controller on the virtual bus; the
valve as ``[timing] valve_policy`` says), reading from its summary the median latency the
simulator measured from each sample to its command's arrival; then `rac simulate --plant
full --latency <that> --valve-policy <the demo's> --bus-frames` with the demo's gain set (the
command then acts at arrival or at the next sample instant, and every sample and command
passes through its frame's resolution, as in the demo). Two second-half RMS errors each,
and their offline/demo ratios: the true one (``y_true - y_d``: the demo pairs its log with
its simulator's position, the figure `rac simulate` reports) and the one of the controller's
position estimate (``y - y_d``, what a bench can measure). Target (issue 15): within 20 %.
The demo is real time on a shared machine, hence several runs; a demo that the supervisor
stopped (e.g. OVERRUN under load) is shown and not counted. ``--controller`` is passed
through to both commands.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from common import machine

from bench.cli.run import EXIT_FAULT, EXIT_SAFE
from bench.logfile import read_csv
from bench.report import position_error_um

RAC = [sys.executable, "-m", "bench.cli.main"]


def rac(*args: str, ok: tuple[int, ...] = (0,)) -> None:
    done = subprocess.run([*RAC, *args], capture_output=True, text=True)
    if done.returncode not in ok:
        raise SystemExit(f"rac {' '.join(args)} failed ({done.returncode}):\n{done.stderr}")


def summary(out: Path) -> dict:
    return json.loads((out / "summary.json").read_text(encoding="utf-8"))


def estimate_um(out: Path) -> float:
    """Second-half RMS of the position estimate's error y - y_d in out/log.csv [um]."""
    log = read_csv(out / "log.csv")
    return position_error_um(log["t"], log["y_d"], log["y"])[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controller", default="pid")
    ap.add_argument("--plant", default="full")
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--config", help="TOML merged over the defaults, for both commands")
    args = ap.parse_args()
    cfg = ["--config", args.config] if args.config else []
    gains = "control" if args.plant == "control" else "bench"  # as `rac demo` picks them
    print(machine())
    print(f"{args.controller} on the {args.plant} plant, {args.duration:g} s, gains {gains}")
    print("second-half RMS [um]: true error (demo, offline, offline/demo) | of the estimate "
          "(demo, offline, offline/demo)")
    print("run  overruns  policy      at valve [us] (p99)   true: demo  offline  ratio"
          "  | estimate: demo  offline  ratio")
    ratios: dict[str, list[float]] = {"true": [], "estimate": []}
    with tempfile.TemporaryDirectory(prefix="rac-latency-") as tmp:
        for i in range(args.runs):
            demo = Path(tmp) / f"demo{i}"
            rac("demo", "--plant", args.plant, "--controller", args.controller,
                "--duration", str(args.duration), "--out", str(demo), *cfg,
                ok=(0, EXIT_FAULT, EXIT_SAFE))  # the supervisor stopped it: shown, not counted
            d = summary(demo)
            latency = d["latency_arrival_s"]  # at the valve; it acts by the same policy
            off = Path(tmp) / f"sim{i}"
            rac("simulate", "--plant", args.plant, "--controller", args.controller,
                "--gains", gains, "--latency", repr(latency), "--valve-policy",
                d["valve_policy"], "--duration", str(args.duration), "--no-plots", "--bus-frames",
                "--out", str(off), *cfg)
            pairs = {"true": (d["true_rms_error_second_half_um"],
                              summary(off)["rms_error_second_half_um"]),
                     "estimate": (d["rms_error_second_half_um"], estimate_um(off))}
            faulted = d.get("fault", "NONE") != "NONE"
            cells = []
            for key, (dm, of) in pairs.items():
                if not faulted:
                    ratios[key].append(of / dm)
                cells.append(f"{dm:10.2f} {of:8.2f} {of / dm:6.3f}")
            print(f"{i:3d}  {d['overruns']:8d}  {d['valve_policy']:10s}  {latency * 1e6:7.0f} "
                  f"({d['latency_arrival_p99_s'] * 1e6:5.0f})   {cells[0]}  | {cells[1]}"
                  + (f"  demo ended in {d['final_state']} ({d['fault']}): not counted"
                     if faulted else ""), flush=True)
    for key, rs in ratios.items():
        if not rs:
            print(f"{key}: no demo run ended without a fault")
            continue
        within = sum(abs(r - 1.0) <= 0.2 for r in rs)
        print(f"{key} error, offline/demo over the {len(rs)} of {args.runs} demo runs without "
              f"a fault: median {statistics.median(rs):.3f}, range {min(rs):.3f}.."
              f"{max(rs):.3f}; {within}/{len(rs)} within 20 %")


if __name__ == "__main__":
    main()
