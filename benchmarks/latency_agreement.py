"""Does an offline run at the measured latency predict the real-time run? (A benchmark, not a test.)

    .venv/bin/python benchmarks/latency_agreement.py [--controller pid] [--runs 5] [--duration 10]

Each run: `rac demo --plant full` (real time, simulator and controller on the virtual bus; the
valve as ``[timing] valve_policy`` says), reading from its summary the median latency the
simulator measured from each sample to its command's arrival; then `rac simulate --plant
full --latency <that> --valve-policy <the demo's> --bus-frames` with the demo's gain set (the
command then acts at arrival or at the next sample instant, and every sample and command
passes through its frame's resolution, as in the demo); prints both second-half RMS
errors and their ratio. The demo's error is the one a bench can measure, of the controller's
position estimate (``y - y_d``: its log has no truth), so the ratio compares the offline run's
same error; the offline run's true error (``y_true - y_d``, what `rac simulate` reports) is
printed beside it. Target (issue 15): within 20 %. The demo is real time on a shared machine, hence
several runs; a demo that the supervisor stopped (e.g. OVERRUN under load) is shown and not
counted. ``--controller`` is passed through to both commands.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from common import machine

from bench.cli.run import EXIT_FAULT, EXIT_SAFE
from bench.logfile import read_csv

RAC = [sys.executable, "-m", "bench.cli.main"]


def rac(*args: str, ok: tuple[int, ...] = (0,)) -> None:
    done = subprocess.run([*RAC, *args], capture_output=True, text=True)
    if done.returncode not in ok:
        raise SystemExit(f"rac {' '.join(args)} failed ({done.returncode}):\n{done.stderr}")


def summary(out: Path) -> dict:
    return json.loads((out / "summary.json").read_text(encoding="utf-8"))


def second_half_rms_um(out: Path, source: str) -> float:
    """Second-half RMS of ``source - y_d`` in out/log.csv [um] (the summary's halves)."""
    log = read_csv(out / "log.csv")
    t = np.asarray(log["t"])
    half = t >= 0.5 * (t[0] + t[-1])
    e = np.asarray(log[source])[half] - np.asarray(log["y_d"])[half]
    return float(1e6 * np.sqrt(np.mean(e * e)))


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
    print("run  demo RMS2 [um]  overruns  policy      at valve [us] (p99)  offline RMS2 [um]"
          "  offline/demo  offline true RMS2 [um]")
    ratios = []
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
            s = summary(off)
            off_um = second_half_rms_um(off, d["position_source"])  # the demo's error
            ratio = off_um / d["rms_error_second_half_um"]
            faulted = d.get("fault", "NONE") != "NONE"
            if not faulted:
                ratios.append(ratio)
            print(f"{i:3d}  {d['rms_error_second_half_um']:14.2f}  {d['overruns']:8d}  "
                  f"{d['valve_policy']:10s}  {latency * 1e6:7.0f} "
                  f"({d['latency_arrival_p99_s'] * 1e6:5.0f})       "
                  f"{off_um:17.2f}  {ratio:12.3f}  {s['rms_error_second_half_um']:10.2f}"
                  + (f"  demo ended in {d['final_state']} ({d['fault']}): not counted"
                     if faulted else ""), flush=True)
    if not ratios:
        print("no demo run ended without a fault")
        return
    within = sum(abs(r - 1.0) <= 0.2 for r in ratios)
    print(f"offline/demo ratio over the {len(ratios)} of {args.runs} demo runs without a "
          f"fault: median {statistics.median(ratios):.3f}, range {min(ratios):.3f}.."
          f"{max(ratios):.3f}; {within}/{len(ratios)} within 20 %")


if __name__ == "__main__":
    main()
