"""Sensor model: what the bench's transducers would report for a true plant state.

Position: encoder quantisation to ``position_resolution`` (round to nearest), plus optional
Gaussian noise before quantising. Pressures: additive Gaussian noise (``pressure_noise_std``).
The generator is a private ``random.Random(seed)``: plain floats, reproducible, independent of
any global RNG; ``reset()`` reseeds, so a reset plant replays the same noise.
"""

from __future__ import annotations

import math
import random

from sim_bus.params import SensorParams


class SensorModel:
    """Seeded measurement model: ``measure(y, p1, p2, ps, pt) -> (y_m, p1_m, p2_m, ps_m, pt_m)``."""

    __slots__ = ("_gauss", "_p_std", "_params", "_rng", "_y_res", "_y_std", "seed")

    def __init__(self, params: SensorParams | None = None, seed: int = 0) -> None:
        self.seed = seed
        self._rng = random.Random(seed)
        self._gauss = self._rng.gauss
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

    def position(self, y: float) -> float:
        """Measured position [m]: optional noise, then quantisation to the resolution; a
        non-finite position (a diverged plant) is reported as it is, for the loop to stop on."""
        if self._y_std > 0.0:
            y += self._gauss(0.0, self._y_std)
        res = self._y_res
        return math.floor(y / res + 0.5) * res if res > 0.0 and math.isfinite(y) else y

    def measure(self, y: float, p1: float, p2: float, ps: float, pt: float
                ) -> tuple[float, float, float, float, float]:
        """(y, p1, p2, ps, pt) as measured [m, Pa]; draws 4 pressure noise samples per call."""
        s = self._p_std
        if s > 0.0:
            g = self._gauss
            return (self.position(y), p1 + g(0.0, s), p2 + g(0.0, s), ps + g(0.0, s),
                    pt + g(0.0, s))
        return self.position(y), p1, p2, ps, pt
