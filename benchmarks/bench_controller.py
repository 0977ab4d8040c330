"""Cost of one controller + estimator step (rac, pid, arc), the 1 kHz path's math (not a test).

    .venv/bin/python benchmarks/bench_controller.py

Inputs are the measurements of a recorded offline run (full model, paper sine), so every
branch sees realistic values. Each call is timed alone with perf_counter_ns; best of 3 runs.
"""

from __future__ import annotations

import time

from common import fmt, machine, percentiles

from bench.config import load_config
from bench.control_step import build_controller
from bench.offline import RunSpec, run_offline
from rac_core.estimator import StateEstimator


def main() -> None:
    cfg = load_config()
    log = run_offline(cfg, RunSpec(plant="full", state="estimated", duration=5.0)).log.to_log()
    # as Python floats, which is what the loop hands the controller (numpy scalars cost 3x)
    cols = ("y_d", "v_d", "a_d", "y_true", "p1", "p2", "ps", "pt")
    rows = list(zip(*(log[c].tolist() for c in cols), strict=True))
    dt = cfg.loop.dt
    clock = time.perf_counter_ns
    print(machine())
    for name in ("rac", "pid", "arc"):
        best = None
        for _ in range(3):
            ctrl = build_controller(cfg, name, "full")
            est = StateEstimator(cfg.estimator, cfg.cylinder, dt)
            ctrl.reset(0.0)
            est.reset(0.0)
            us = []
            for yd, vd, ad, ym, p1, p2, ps, pt in rows:
                t0 = clock()
                x = est.update(ym, p1, p2, dt)
                ctrl.update((yd, vd, ad, 0.0), x, (p1, p2, ps, pt), dt)
                us.append((clock() - t0) / 1e3)
            p = percentiles(us)
            if best is None or p["median"] < best["median"]:
                best = p
        print(f"{name} + estimator step [us]: {fmt(best)}")


if __name__ == "__main__":
    main()
