"""The fixed-rate ticker: absolute deadlines, overruns skipped and counted, never a burst."""

import pytest

from canbus.clock import VirtualClock
from canbus.rate import FixedRate


def test_deadlines_do_not_drift_with_late_wakeups() -> None:
    clock = VirtualClock()
    rate = FixedRate(1e-3, clock=clock, sleep=clock.sleep, spin_s=0.0)
    for k in range(5):
        assert rate.wait() == k
        clock.advance(0.3e-3)  # work done in the tick
    assert clock() == pytest.approx(4e-3 + 0.3e-3)
    assert rate.overruns == 0


def test_an_overrun_skips_the_missed_ticks_without_bursting() -> None:
    clock = VirtualClock()
    rate = FixedRate(1e-3, clock=clock, sleep=clock.sleep, spin_s=0.0)
    assert rate.wait() == 0
    clock.advance(3.5e-3)  # a tick that took 3.5 periods
    assert rate.wait() == 3  # ticks 1 and 2 are gone, counted, not run
    assert rate.overruns == 2
    assert rate.lateness == pytest.approx(0.5e-3)
    assert rate.wait() == 4  # and the next one is on the original grid
    assert clock() == pytest.approx(4e-3)


def test_shift_moves_the_grid() -> None:
    clock = VirtualClock()
    rate = FixedRate(1e-3, clock=clock, sleep=clock.sleep, spin_s=0.0)
    rate.wait()
    rate.shift(0.2e-3)
    rate.wait()
    assert clock() == pytest.approx(1.2e-3)


def test_period_must_be_positive() -> None:
    with pytest.raises(ValueError):
        FixedRate(0.0)


def test_restart_counts_from_the_next_deadline() -> None:
    clock = VirtualClock()
    rate = FixedRate(1e-3, clock=clock, sleep=clock.sleep, spin_s=0.0)
    rate.wait()
    clock.advance(2.5e-3)
    assert rate.wait() == 2 and rate.overruns == 1
    rate.restart()
    assert (rate.tick, rate.overruns) == (0, 0)
    assert rate.wait() == 0
    assert clock() == pytest.approx(3e-3)  # the deadline that was next: still on the grid
