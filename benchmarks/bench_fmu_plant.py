"""Plant cost per tick through an FMU: our full model as itself and as `rac fmu export`'s FMU.

    .venv/bin/python benchmarks/bench_fmu_plant.py [--ticks 5000] [--repeat 3]

``step(u, 1 ms) + measure()`` per call with ``perf_counter``, median, p90 and p99 over
``--ticks`` calls, best run of ``--repeat`` (the machine is shared and noisy). The FMU is
exported to a temporary directory first (the [fmu] extra). Not a test: timing never goes in
tests (docs/interop.md has the figures).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from bench.config import load_config
from bench.fmu_export import export_fmu
from sim_bus.plant import make_plant


def time_kind(kind: str, ticks: int) -> tuple[float, float, float]:
    cfg = load_config()
    plant = make_plant(kind, cfg.plant, fmu=cfg.fmu)
    ts = []
    for k in range(ticks):
        u = 1.0 if (k // 200) % 2 else -1.0
        t0 = time.perf_counter()
        plant.step(u, 1e-3)
        plant.measure()
        ts.append(time.perf_counter() - t0)
    close = getattr(plant, "close", None)
    if close is not None:
        close()
    ts.sort()
    return ts[len(ts) // 2], ts[int(0.9 * len(ts))], ts[int(0.99 * len(ts))]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=5000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        fmu = export_fmu(load_config(), Path(tmp) / "RacPlant.fmu", "full")
        print("plant                median us    p90 us    p99 us   (best of", args.repeat, ")")
        for kind, label in (("full", "full (ours)"), (f"fmu:{fmu}", "full through the FMU")):
            best = min((time_kind(kind, args.ticks) for _ in range(args.repeat)),
                       key=lambda r: r[0])
            print(f"{label:20s} {best[0] * 1e6:9.1f} {best[1] * 1e6:9.1f} {best[2] * 1e6:9.1f}")


if __name__ == "__main__":
    main()
