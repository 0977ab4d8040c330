"""sim_bus.sensors: position quantisation, seeded reproducible pressure noise."""

from __future__ import annotations

import math
import statistics

import pytest

from rac_core.model import BAR
from sim_bus.params import SensorParams
from sim_bus.sensors import SensorModel


def test_position_is_quantised_to_one_micrometre() -> None:
    s = SensorModel(SensorParams(pressure_noise_std=0.0))
    for y in (0.0, 1.23456789e-3, -7.77e-3, 0.1649999):
        ym = s.measure(y, 0.0, 0.0, 0.0, 0.0)[0]
        assert abs(ym - y) <= 0.5e-6 + 1e-15
        assert ym / 1e-6 == pytest.approx(round(ym / 1e-6), abs=1e-6)
    assert s.position(1.2e-6 + 0.49e-6) == pytest.approx(1e-6 * 2)
    assert s.position(1.2e-6) == pytest.approx(1e-6)


def test_noise_is_seeded_and_reproducible() -> None:
    def draw(seed: int) -> list[tuple[float, ...]]:
        s = SensorModel(SensorParams(), seed)
        return [s.measure(1e-3, 30 * BAR, 40 * BAR, 70 * BAR, 1 * BAR) for _ in range(50)]

    assert draw(7) == draw(7)
    assert draw(7) != draw(8)
    s = SensorModel(SensorParams(), 7)
    first = [s.measure(0.0, 0.0, 0.0, 0.0, 0.0) for _ in range(5)]
    s.reset()
    assert [s.measure(0.0, 0.0, 0.0, 0.0, 0.0) for _ in range(5)] == first


def test_pressure_noise_std() -> None:
    s = SensorModel(SensorParams(), 3)
    e = [s.measure(0.0, 35 * BAR, 0.0, 0.0, 0.0)[1] - 35 * BAR for _ in range(4000)]
    assert statistics.fmean(e) == pytest.approx(0.0, abs=0.01 * BAR)
    assert statistics.pstdev(e) == pytest.approx(0.05 * BAR, rel=0.06)


def test_noise_free_sensor_passes_through() -> None:
    s = SensorModel(SensorParams(position_resolution=0.0, pressure_noise_std=0.0))
    assert s.measure(math.pi * 1e-3, 1.0, 2.0, 3.0, 4.0) == (math.pi * 1e-3, 1.0, 2.0, 3.0, 4.0)


@pytest.mark.parametrize("y_std", [0.0, 2e-7])
def test_noise_is_random_gauss_bit_for_bit(y_std: float) -> None:
    """The written-out Box-Muller pairs are random.Random.gauss's stream, float for float,
    with the position noise on too (an odd number of samples per call: a kept sample),
    and again after a reset."""
    import random

    sp = SensorParams(position_resolution=0.0, position_noise_std=y_std)
    s = SensorModel(sp, seed=3)
    for _ in range(2):
        g = random.Random(3).gauss
        for k in range(200):
            y, p1, p2, ps, pt = 1e-3 * k, 30 * BAR, 40 * BAR, 70 * BAR, 1 * BAR
            ym = y + g(0.0, y_std) if y_std > 0.0 else y
            want = (ym, p1 + g(0.0, sp.pressure_noise_std), p2 + g(0.0, sp.pressure_noise_std),
                    ps + g(0.0, sp.pressure_noise_std), pt + g(0.0, sp.pressure_noise_std))
            assert s.measure(y, p1, p2, ps, pt) == want
        s.reset()
