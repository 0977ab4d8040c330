"""Shared bits of the benchmark scripts: percentiles and the machine line."""

from __future__ import annotations

import os
import platform
import statistics

import rac_native


def percentiles(samples_us: list[float]) -> dict[str, float]:
    """median, p99, p99.9 and max of a list of microsecond samples."""
    s = sorted(samples_us)
    n = len(s)

    def q(p: float) -> float:
        return s[min(n - 1, int(p * n))]

    return {"median": statistics.median(s), "p99": q(0.99), "p99.9": q(0.999), "max": s[-1]}


def fmt(p: dict[str, float]) -> str:
    return "  ".join(f"{k} {v:8.2f}" for k, v in p.items())


def machine() -> str:
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return (f"{platform.python_implementation()} {platform.python_version()}, "
            f"{os.cpu_count()} CPUs, {platform.machine()}, load average {load:.2f}; "
            f"{rac_native.describe()}")
