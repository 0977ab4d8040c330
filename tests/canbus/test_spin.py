"""canbus.spin: the adaptive back-off, and spinning only when pinned."""

from __future__ import annotations

import pytest

from canbus import spin as spinmod
from canbus.spin import AdaptiveSpin, lockstep_spin


def test_adaptive_spin_backs_off_while_spins_miss_and_comes_back_when_they_catch() -> None:
    spin = AdaptiveSpin(2e-3)
    assert spin.budget() == 2e-3
    skipped = []
    for _ in range(12):  # every spin runs out: skip 1, 2, 4, ... receives, at most 1024
        spin.record(False)
        n = 0
        while spin.budget() == 0.0:
            n += 1
        skipped.append(n)
    assert skipped == [1, 2, 4, 8, 16, 32, 64, 128, 256, 512, 1024, 1024]
    assert spin.misses == 12 and spin.hits == 0
    for _ in range(11):  # the probes catch their frames: the back-off halves each time
        spin.record(True)
    assert spin.backoff == 0 and spin.hits == 11
    assert [spin.budget() for _ in range(3)] == [2e-3] * 3  # spinning on every receive
    spin.record(False)  # one slow answer (a GC pause, a slow tick): one receive skipped
    assert [spin.budget() for _ in range(2)] == [0.0, 2e-3]
    with pytest.raises(ValueError, match="spin_s"):
        AdaptiveSpin(-1.0)


@pytest.mark.parametrize(("cpus", "spin"), [({0}, 2e-3), (set(range(64)), 0.0)])
def test_a_lockstep_node_spins_only_when_pinned(monkeypatch, cpus, spin) -> None:
    monkeypatch.setattr(spinmod.os, "sched_getaffinity", lambda pid: cpus)
    monkeypatch.setattr(spinmod.os, "cpu_count", lambda: 64)
    assert lockstep_spin(2e-3).spin_s == spin
