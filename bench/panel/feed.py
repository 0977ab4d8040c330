"""The panel's data: a ring of the run's rows, what each browser has not seen yet, decimated.

Rows come at the loop's rate (1 kHz: one per tick from the log, one per POS_FB on the bus)
as the columns of :data:`COLUMNS`; :class:`Feed` keeps the last ``capacity`` of them. A
browser asks for what came after its cursor (:meth:`Feed.since`), every ``stride``-th row
(one per ``stride`` ticks, aligned on the row count so that successive calls join without a
gap or a repeat); :meth:`Feed.window` gives the last ``seconds`` of rows, at most
``max_points`` of them (the first fill of a page, a recorded run). :func:`percentiles` and
:func:`histogram` are the timing panel's numbers. numpy only; no web framework here.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

#: What the panel plots, SI; nan where a source has no such value.
COLUMNS = ("t", "y_d", "y", "e", "u", "p1", "p2", "ps", "pt",
           "est1", "est2", "est3", "est4", "est5",  # estimates: 0 at the lower bound, 1 upper
           "tick_late_s", "compute_s", "fb_age_s", "state", "fault")
INDEX = {c: i for i, c in enumerate(COLUMNS)}
N_EST = 5


class Feed:
    """A ring of the last ``capacity`` rows of :data:`COLUMNS`; ``count`` rows ever added."""

    def __init__(self, capacity: int = 120_000) -> None:
        if capacity < 1:
            raise ValueError("capacity must be >= 1")
        self.capacity = capacity
        self._buf = np.full((capacity, len(COLUMNS)), np.nan)
        self.count = 0  # rows added since the start (the cursor's unit)

    def extend(self, rows: np.ndarray) -> None:
        """Append rows (n, len(COLUMNS)); older rows fall off the ring."""
        rows = np.asarray(rows, dtype=float)
        if rows.ndim != 2 or rows.shape[1] != len(COLUMNS):
            raise ValueError(f"rows must be (n, {len(COLUMNS)}), not {rows.shape}")
        n = rows.shape[0]
        if n > self.capacity:
            rows, self.count = rows[-self.capacity:], self.count + n - self.capacity
            n = self.capacity
        start = self.count % self.capacity
        first = min(n, self.capacity - start)
        self._buf[start:start + first] = rows[:first]
        self._buf[:n - first] = rows[first:]
        self.count += n

    def _rows(self, lo: int, hi: int) -> np.ndarray:
        """Rows with absolute indices lo..hi-1 (all within the ring)."""
        if hi <= lo:
            return self._buf[:0]
        a, b = lo % self.capacity, hi % self.capacity
        if a < b or b == 0:
            return self._buf[a:b or self.capacity]
        return np.concatenate((self._buf[a:], self._buf[:b]))

    @property
    def oldest(self) -> int:
        """Absolute index of the oldest row still held."""
        return max(0, self.count - self.capacity)

    def since(self, cursor: int, stride: int = 1) -> tuple[np.ndarray, int]:
        """Rows after ``cursor`` whose absolute index is a multiple of ``stride``, and the new
        cursor. A cursor older than the ring starts at its oldest row."""
        if stride < 1:
            raise ValueError("stride must be >= 1")
        lo = max(cursor, self.oldest)
        first = -(-lo // stride) * stride  # the first multiple of stride at or after lo
        rows = self._rows(first, self.count)[::stride] if first < self.count else self._buf[:0]
        return rows, self.count

    def window(self, seconds: float, max_points: int) -> np.ndarray:
        """The rows of the last ``seconds`` (by the t column), every k-th so that at most
        ``max_points`` remain; the newest row is always the last."""
        if max_points < 1:
            raise ValueError("max_points must be >= 1")
        rows = self._rows(self.oldest, self.count)
        if not len(rows):
            return rows
        t = rows[:, 0]
        rows = rows[t >= t[-1] - seconds] if math.isfinite(seconds) else rows
        k = max(1, math.ceil(len(rows) / max_points))
        return rows[::-1][::k][::-1]  # stride back from the newest


def percentiles(x: np.ndarray) -> dict[str, float]:
    """p50, p99 and max of the finite values (nan when none)."""
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if not len(x):
        return {"p50": math.nan, "p99": math.nan, "max": math.nan, "n": 0}
    p50, p99 = np.percentile(x, [50, 99])
    return {"p50": float(p50), "p99": float(p99), "max": float(x.max()), "n": len(x)}


def histogram(x: np.ndarray, edges: np.ndarray) -> list[int]:
    """Counts of the finite values in each bin of ``edges``; the last bin takes the rest."""
    x = np.asarray(x, dtype=float)
    x = np.clip(x[np.isfinite(x)], edges[0], edges[-1])
    return np.histogram(x, bins=edges)[0].astype(int).tolist()


def normalise(value: Any, lo: float, hi: float) -> Any:
    """An estimate's (a float's, or an array's each) place in its projection box: 0 at
    ``lo``, 1 at ``hi``; nan for a box of no width."""
    return (value - lo) / (hi - lo) if hi > lo else math.nan


#: How a window's ticks lie between its quantiles (:func:`window_summary`): (from, to, share).
_PIECES = ((1, 2, 0.50), (2, 3, 0.49), (3, 4, 0.01))


def window_summary(w: np.ndarray, edges: np.ndarray) -> dict[str, Any]:
    """The timing panel's numbers from windows' (n, min, p50, p99, max) rows (CTRL_TIMING_*):
    each window's n ticks spread uniformly, half over [min, p50], 49 % over [p50, p99], 1 %
    over [p99, max]; counts per bin of ``edges`` (the last bin takes the rest), p50 and p99 of
    that spread (exact when the windows are alike), the largest max, the ticks. The counts
    are fractional (0.45 of a tick in a bin of the 1 % tail still draws a bar)."""
    w = np.asarray(w, dtype=float).reshape(-1, 5)
    w = w[w[:, 0] > 0]
    nbins = len(edges) - 1
    if not len(w):
        return {"p50": math.nan, "p99": math.nan, "max": math.nan, "n": 0, "hist": [0] * nbins}
    lo = np.concatenate([w[:, a] for a, _, _ in _PIECES])
    hi = np.concatenate([w[:, b] for _, b, _ in _PIECES])
    mass = np.concatenate([w[:, 0] * share for _, _, share in _PIECES])
    a, b = np.clip(lo, edges[0], edges[-1]), np.clip(hi, edges[0], edges[-1])
    width = b - a
    span = np.clip(np.minimum(b[:, None], edges[None, 1:])
                   - np.maximum(a[:, None], edges[None, :-1]), 0.0, None)
    share = np.where(width[:, None] > 0, span / np.where(width > 0, width, 1.0)[:, None], 0.0)
    point = np.clip(np.searchsorted(edges, a, side="right") - 1, 0, nbins - 1)
    share[width <= 0, point[width <= 0]] = 1.0
    hist = (mass[:, None] * share).sum(axis=0)
    # the spread's distribution function at every piece's ends, then its quantiles
    xs = np.unique(np.concatenate((lo, hi)))
    seg = hi - lo
    frac = np.where(seg[:, None] > 0,
                    np.clip((xs[None, :] - lo[:, None]) / np.where(seg > 0, seg, 1.0)[:, None],
                            0.0, 1.0),
                    (xs[None, :] >= lo[:, None]).astype(float))
    cdf = (mass[:, None] * frac).sum(axis=0) / mass.sum()
    p50, p99 = (float(np.interp(q, cdf, xs)) for q in (0.5, 0.99))
    return {"p50": p50, "p99": p99, "max": float(w[:, 4].max()), "n": int(w[:, 0].sum()),
            "hist": np.round(hist, 2).tolist()}  # fractions: a bin of rare ticks shows
