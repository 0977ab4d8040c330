"""Sensor model: what the bench's transducers would report for a true plant state.

Position: encoder quantisation to ``position_resolution`` (round to nearest), plus optional
Gaussian noise before quantising. Pressures: additive Gaussian noise (``pressure_noise_std``).
The generator is a private ``random.Random(seed)``: plain floats, reproducible, independent of
any global RNG; ``reset()`` reseeds, so a reset plant replays the same noise. The normal
samples are ``random.Random.gauss``'s (its Box-Muller pair from two ``random()`` draws, the
second kept for the next sample), written out here: the four calls a tick were a seventh of
the native build's tick (``tests/sim_bus/test_sim_sensors.py`` holds the stream to gauss's).
"""

from __future__ import annotations

import math
import random

from sim_bus.params import SensorParams

TWOPI = 2.0 * math.pi  # random.TWOPI


class SensorModel:
    """Seeded measurement model: ``measure(y, p1, p2, ps, pt) -> (y_m, p1_m, p2_m, ps_m, pt_m)``."""

    __slots__ = ("_p_std", "_params", "_random", "_rng", "_spare", "_y_res", "_y_std", "seed")

    def __init__(self, params: SensorParams | None = None, seed: int = 0) -> None:
        self.seed = seed
        self._rng = random.Random(seed)
        self._random = self._rng.random
        self._spare = math.nan  # gauss's gauss_next (nan: none kept)
        self.params = params if params is not None else SensorParams()

    @property
    def params(self) -> SensorParams:
        """The sensor parameters; setting them keeps the noise stream (no reseed)."""
        return self._params

    @params.setter
    def params(self, params: SensorParams) -> None:
        self._params = params
        self._y_res = params.position_resolution
        self._y_std = params.position_noise_std
        self._p_std = params.pressure_noise_std

    def reset(self) -> None:
        """Restart the noise stream from the seed."""
        self._rng.seed(self.seed)
        self._spare = math.nan

    def _normal(self) -> float:
        """One standard normal sample: ``random.Random.gauss(0.0, 1.0)``'s, bit for bit."""
        z = self._spare
        if z == z:
            self._spare = math.nan
            return z
        x2pi = self._random() * TWOPI
        g2rad = math.sqrt(-2.0 * math.log(1.0 - self._random()))
        self._spare = math.sin(x2pi) * g2rad
        return math.cos(x2pi) * g2rad

    def position(self, y: float) -> float:
        """Measured position [m]: optional noise, then quantisation to the resolution; a
        non-finite position (a diverged plant) is reported as it is, for the loop to stop on."""
        if self._y_std > 0.0:
            y += 0.0 + self._normal() * self._y_std
        res = self._y_res
        return math.floor(y / res + 0.5) * res if res > 0.0 and math.isfinite(y) else y

    def measure(self, y: float, p1: float, p2: float, ps: float, pt: float
                ) -> tuple[float, float, float, float, float]:
        """(y, p1, p2, ps, pt) as measured [m, Pa]; draws 4 pressure noise samples per call."""
        s = self._p_std
        if s > 0.0:
            ym = self.position(y)
            # four samples = two Box-Muller pairs (the _normal above, inlined), shifted by
            # one when a sample is kept from before (position noise draws an odd number)
            rnd = self._random
            z = self._spare
            x2pi = rnd() * TWOPI
            g2rad = math.sqrt(-2.0 * math.log(1.0 - rnd()))
            za, zb = math.cos(x2pi) * g2rad, math.sin(x2pi) * g2rad
            x2pi = rnd() * TWOPI
            g2rad = math.sqrt(-2.0 * math.log(1.0 - rnd()))
            zc, zd = math.cos(x2pi) * g2rad, math.sin(x2pi) * g2rad
            if z == z:  # the kept sample first; the last one is kept for the next call
                self._spare = zd
                zd, zc, zb, za = zc, zb, za, z
            # gauss(mu, sigma) returns mu + z*sigma: 0.0 + z*s, the same float
            return (ym, p1 + (0.0 + za * s), p2 + (0.0 + zb * s), ps + (0.0 + zc * s),
                    pt + (0.0 + zd * s))
        return self.position(y), p1, p2, ps, pt
