"""The identification's command dither: a sum of sines added to the controller's command.

``bench.excite.Design.dither`` designs it; the offline run (``RunSpec.dither``) and the bus
loop (``LoopOptions.dither``, `rac run --dither`) add it the same way, from the time the
control run started. Plain floats: it runs in the 1 kHz path.
"""

from __future__ import annotations

import math
from collections.abc import Iterable


class Dither:
    """(amplitude [V], frequency [Hz], phase [rad]) per sine; ``d(t)`` is their sum [V]."""

    __slots__ = ("_sines",)

    def __init__(self, sines: Iterable[tuple[float, float, float]] = ()) -> None:
        self._sines = tuple((float(a), 2.0 * math.pi * float(f), float(ph)) for a, f, ph in sines)

    def __bool__(self) -> bool:
        return bool(self._sines)

    def __call__(self, t: float) -> float:
        sin = math.sin
        s = 0.0
        for a, w, ph in self._sines:
            s += a * sin(w * t + ph)
        return s
