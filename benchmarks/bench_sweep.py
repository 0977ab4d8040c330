"""Throughput of `rac sweep`: simulated seconds per wall second by engine and workers (not a test).

    RAC_NATIVE=0 .venv/bin/python benchmarks/bench_sweep.py [RUNS] [DURATION_S]
    RAC_NATIVE=1 .venv/bin/python benchmarks/bench_sweep.py [RUNS] [DURATION_S]   # make native

A grid of RUNS runs (pid and arc over block.scale) of DURATION_S each, no figures, timed from
the first submission to the last row written, on the local pool (1 and 2 processes) and, when
Dask distributed is installed, a LocalCluster of 2 workers (its start-up counted). Each line
ends with the load average when it finished (the machine is shared: compare lines of one
invocation, not across days).
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

from common import machine

from bench.sweep import engine_available, expand, run_sweep


def main() -> None:
    runs_n = int(sys.argv[1]) if len(sys.argv) > 1 else 8
    duration = float(sys.argv[2]) if len(sys.argv) > 2 else 5.0
    scales = [0.5 + i * 1.5 / max(1, runs_n // 2 - 1) for i in range(runs_n // 2)]
    spec = {"duration": duration, "grid": {"controller": ["pid", "arc"],
                                           "block.scale": scales}}
    runs = expand(spec)
    print(machine())
    engines = [("local", 1), ("local", 2)]
    if engine_available() == "dask":
        engines.append(("dask", 2))
    for engine, workers in engines:
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            run_sweep(runs, Path(tmp) / "results.csv", engine, workers)
            wall = time.perf_counter() - t0
        sim = len(runs) * duration
        print(f"{engine:5s} x{workers}: {len(runs)} runs of {duration:g} s in {wall:.1f} s "
              f"wall: {sim / wall:.1f} simulated s per wall s (load {os.getloadavg()[0]:.1f})",
              flush=True)


if __name__ == "__main__":
    main()
