"""The fault soak, short (benchmarks/fault_soak.py; its 10 minutes are a benchmark, not a test).

Lockstep in one process, one random fault per episode (drops, a stall, garbage on unknown and
on POS_FB's own ID, the simulator going away), each episode a restarted simulator and a new
controller session: every fault ends as its bound says, every tick the controller ran is
logged. Before, corrupted feedback in lockstep hung the run (frames kept coming, no valid pair,
no step and no timeout), and a second session climbed at the re-send rate.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

pytestmark = [pytest.mark.integration, pytest.mark.slow]

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))


def test_every_fault_of_a_short_soak_ends_within_its_bound() -> None:
    from fault_soak import FAULTS, soak

    r = soak(minutes=len(FAULTS) * 2.0 / 60, episode_s=2.0, seed=1, out=lambda line: None)
    assert r["broken"] == [], r["broken"]
    assert all(r["faults"][f] >= 1 for f in FAULTS), r["faults"]
