"""Waypoint files for the `waypoints` reference: CSV of time [s], position [m] per line."""

from __future__ import annotations

import csv
import dataclasses
import math
from pathlib import Path

from bench.config import BenchConfig
from bench.errors import ConfigError

#: The most waypoints a file may hold: 100000 build their spline in 3.4 s here (1e6 took 52 s
#: and 1.8 GB); that is one a millisecond for 100 s.
MAX_WAYPOINTS = 100_000


def read_waypoints_csv(path: str | Path) -> tuple[list[float], list[float]]:
    """(times, positions) from a two-column CSV; a header line and '#' comments are skipped.
    Every value finite, at most ``MAX_WAYPOINTS`` rows; else a ConfigError naming the line."""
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
                if not (math.isfinite(t) and math.isfinite(y)):
                    raise ConfigError(f"{p}:{n}: time and position must be finite, got {row}")
                times.append(t)
                positions.append(y)
                if len(times) > MAX_WAYPOINTS:
                    raise ConfigError(f"{p}: more than {MAX_WAYPOINTS} waypoints")
    except FileNotFoundError as exc:
        raise ConfigError(f"waypoint file not found: {p}") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{p}: cannot read: {exc}") from exc
    if len(times) < 2:
        raise ConfigError(f"{p}: need at least two waypoints")
    return times, positions


def with_waypoints(cfg: BenchConfig, path: str | Path) -> BenchConfig:
    """The config with its reference set to the waypoints of a CSV file (the configured
    ``[reference.params.waypoints]`` method kept)."""
    own = {k: v for k, v in cfg.reference.params.get("waypoints", {}).items()
           if k not in ("times", "positions")}  # the method stays
    params = {**cfg.reference.params, "waypoints": {**own, "file": str(path)}}
    ref = dataclasses.replace(cfg.reference, trajectory="waypoints", params=params)
    return dataclasses.replace(cfg, reference=ref)
