"""Waypoint files for the `waypoints` reference: CSV of time [s], position [m] per line."""

from __future__ import annotations

import csv
import dataclasses
from pathlib import Path

from bench.config import BenchConfig
from bench.errors import ConfigError


def read_waypoints_csv(path: str | Path) -> tuple[list[float], list[float]]:
    """(times, positions) from a two-column CSV; a header line and '#' comments are skipped."""
    p = Path(path)
    times: list[float] = []
    positions: list[float] = []
    try:
        with open(p, newline="", encoding="utf-8") as f:
            for n, row in enumerate(csv.reader(f), start=1):
                if not row or row[0].lstrip().startswith("#"):
                    continue
                try:
                    t, y = float(row[0]), float(row[1])
                except (ValueError, IndexError):
                    if n == 1:
                        continue  # a header
                    raise ConfigError(f"{p}:{n}: expected 'time, position', got {row}") from None
                times.append(t)
                positions.append(y)
    except FileNotFoundError as exc:
        raise ConfigError(f"waypoint file not found: {p}") from exc
    if len(times) < 2:
        raise ConfigError(f"{p}: need at least two waypoints")
    return times, positions


def with_waypoints(cfg: BenchConfig, path: str | Path) -> BenchConfig:
    """The config with its reference set to the waypoints of a CSV file."""
    params = {**cfg.reference.params, "waypoints": {"file": str(path)}}
    ref = dataclasses.replace(cfg.reference, trajectory="waypoints", params=params)
    return dataclasses.replace(cfg, reference=ref)
