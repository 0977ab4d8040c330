"""Plant cost per simulated millisecond, and the sub-step convergence study (docs/plant.md).

    .venv/bin/python benchmarks/bench_plant.py                 # timing, both plants
    .venv/bin/python benchmarks/bench_plant.py --convergence   # the study table (about 30 s)

Timing: ``step(u, 1 ms)`` alone and ``step + measure + truth`` (what a closed loop calls each
tick), per call with ``perf_counter_ns``, median and p99 over ``--ticks`` calls, best of
``--repeat`` runs (the machine is shared and noisy; the best run is the least disturbed).
Inputs: 'sine' = 3 V at 10 rad/s (what tracking the reference needs), 'study' = the
convergence-study command repeated every 1 s (sine then steps: friction reversals, the guard
at work).
Not a test: timing never goes in tests.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from collections.abc import Callable

from sim_bus.plant import convergence_study, make_plant, study_command


def _inputs() -> dict[str, Callable[[float], float]]:
    return {"sine": lambda t: 3.0 * math.sin(10.0 * t), "study": lambda t: study_command(t % 1.0)}


def time_plant(kind: str, command: Callable[[float], float], ticks: int, substeps: int | None,
               full_tick: bool) -> tuple[float, float, float]:
    """(median, p99, mean) [us] per 1 ms step over ``ticks`` steps after a warm-up."""
    plant = make_plant(kind, substeps=substeps)  # type: ignore[arg-type]
    clock = time.perf_counter_ns
    dt = 1e-3
    for k in range(100):
        plant.step(command(k * dt), dt)
    plant.reset()
    us = []
    for k in range(ticks):
        u = command(k * dt)
        t0 = clock()
        plant.step(u, dt)
        if full_tick:
            plant.measure()
            plant.truth()
        us.append((clock() - t0) * 1e-3)
    us.sort()
    return statistics.median(us), us[min(len(us) - 1, int(0.99 * len(us)))], statistics.fmean(us)


def timing(ticks: int, repeat: int, substeps: int | None) -> None:
    print(f"per simulated ms [us], {ticks} ticks, best of {repeat} runs")
    print(f"{'plant':8s} {'input':6s} {'call':22s} {'N':>3s} "
          f"{'median':>8s} {'p99':>8s} {'mean':>8s}")
    for kind in ("full", "control"):
        n = substeps or make_plant(kind).substeps  # type: ignore[arg-type]
        for name, cmd in _inputs().items():
            for full_tick in (False, True):
                runs = [time_plant(kind, cmd, ticks, n, full_tick) for _ in range(repeat)]
                med, p99, mean = min(runs)
                call = "step+measure+truth" if full_tick else "step"
                print(f"{kind:8s} {name:6s} {call:22s} {n:3d} {med:8.1f} {p99:8.1f} {mean:8.1f}")


def convergence(reference: int, duration: float) -> None:
    """Print the study as the markdown table of docs/plant.md."""
    print(f"max/RMS |y - y_ref| at 1 ms ticks vs RK4 with {reference} sub-steps/ms; "
          f"input: study_command over {duration} s (sine to {duration / 2} s, then steps); "
          "cost: median us per step, sine input and study input")
    for kind in ("full", "control"):
        print(f"\n{kind} model")
        print("| N | max dy, sine [um] | max dy, steps [um] | RMS dy [um] | max dp1 [bar] "
              "| us/ms sine | us/ms study |")
        print("|---:|---:|---:|---:|---:|---:|---:|")
        for n, e_sine, e_steps, rms, dp in convergence_study(
                kind, (1, 2, 3, 4, 5, 6, 8, 10, 16), reference, duration):  # type: ignore[arg-type]
            cost = [min(time_plant(kind, cmd, 1000, n, False)[0] for _ in range(3))
                    for cmd in _inputs().values()]
            print(f"| {n} | {e_sine * 1e6:.4f} | {e_steps * 1e6:.4f} | {rms * 1e6:.4f} | "
                  f"{dp / 1e5:.5f} | {cost[0]:.1f} | {cost[1]:.1f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--ticks", type=int, default=3000, help="steps per timing run")
    ap.add_argument("--repeat", type=int, default=3, help="timing runs (best is reported)")
    ap.add_argument("--substeps", type=int, default=None, help="override the default N")
    ap.add_argument("--convergence", action="store_true", help="print the sub-step study")
    ap.add_argument("--reference", type=int, default=200, help="reference sub-steps per ms")
    ap.add_argument("--duration", type=float, default=1.0, help="study duration [s]")
    args = ap.parse_args()
    if args.convergence:
        convergence(args.reference, args.duration)
    else:
        timing(args.ticks, args.repeat, args.substeps)


if __name__ == "__main__":
    main()
