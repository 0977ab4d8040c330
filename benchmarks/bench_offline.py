"""Offline closed loop speed: real-time factor of a 10 s run on each plant (not a test).

    .venv/bin/python benchmarks/bench_offline.py
"""

from __future__ import annotations

import statistics

from common import machine

from bench.config import load_config
from bench.offline import RunSpec, run_offline


def main() -> None:
    cfg = load_config()
    print(machine())
    for plant in ("full", "control"):
        for ctrl in ("rac", "pid"):
            rtf = [run_offline(cfg, RunSpec(plant=plant, controller=ctrl, duration=10.0))
                   .extra["real_time_factor"] for _ in range(3)]
            med = statistics.median(rtf)
            print(f"{plant:7s} {ctrl:4s} 10 s run: real-time factor median {med:5.1f}x"
                  f" (min {min(rtf):.1f}x, max {max(rtf):.1f}x)")


if __name__ == "__main__":
    main()
