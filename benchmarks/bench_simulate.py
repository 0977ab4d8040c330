"""Wall time of `rac simulate` with its log and ten figures, against its simulation (not a test).

    RAC_NATIVE=0 .venv/bin/python benchmarks/bench_simulate.py [DURATION_S] [ROUNDS]

Runs ``rac simulate --duration DURATION_S`` (20) ROUNDS (3) times, each in a new process, as a
user would, and prints per round: the command's wall time, its CPU time (user + sys of it and
of its figure workers), the simulation's own wall time (``summary.json``'s ``wall_time_s``) and
the ratio of the two walls (the issue's goal: at most 2), with the load average. The machine
is shared: compare rounds of one invocation (or two invocations run in the same minutes, e.g.
with PYTHONPATH set to another checkout), not across days.
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from common import machine


def one(duration: float, out: Path) -> tuple[float, float, float]:
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "bench.cli.main", "simulate", "--duration",
                    f"{duration:g}", "--out", str(out), "--overwrite"], check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    sim = json.loads((out / "summary.json").read_text())["wall_time_s"]
    figures = len(list(out.glob("fig*.png")))
    assert figures == 10, f"{figures} figures"
    return wall, cpu, sim


def main() -> None:
    duration = float(sys.argv[1]) if len(sys.argv) > 1 else 20.0
    rounds = int(sys.argv[2]) if len(sys.argv) > 2 else 3
    print(machine())
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(rounds):
            wall, cpu, sim = one(duration, Path(tmp) / "run")
            print(f"round {i + 1}: rac simulate --duration {duration:g}: {wall:.2f} s wall, "
                  f"{cpu:.2f} s CPU; simulation {sim:.2f} s wall; ratio {wall / sim:.2f} "
                  f"(load {os.getloadavg()[0]:.1f})", flush=True)


if __name__ == "__main__":
    main()
