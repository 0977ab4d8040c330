"""Reference trajectories: callables ``traj(t) -> (y, v, a, j)`` in plain floats, SI.

The RAC's chi of eq. (12) needs the reference jerk (``-a_d_dot``), so every trajectory here is
C^3 in time (y, v, a and j continuous) wherever the controller uses it. Setup may use numpy;
evaluation per sample is plain-float math (O(1), or O(log n) by bisection for piecewise ones).

Provided:

- ``PaperSine``: the paper's y_d = 0.01*sin(10 t) (sec. 4).
- ``PointToPoint`` / ``MoveSequence``: septic (7th-order) smoothstep moves, zero v, a, j at
  both ends; a sequence adds dwells.
- ``MultiSine``: sum of harmonics of a base frequency (Schroeder phases by default), scaled
  down if needed so the peak |y - offset|, |v|, |a|, |j| stay within given limits.
- ``Waypoints``: C^3 septic interpolation through (t_i, y_i) (an interpolating spline, or
  ramp-and-hold segments); at rest at the first and last point.
- ``StartupBlend``: starts at the measured position at rest and blends into a trajectory.
- ``make_trajectory(name, **params)``: factory by name for the CLI.
"""

from __future__ import annotations

import inspect
import math
from bisect import bisect_right
from collections.abc import Callable, Sequence
from typing import Protocol

import numpy as np

State4 = tuple[float, float, float, float]


class Trajectory(Protocol):
    """A reference: ``traj(t)`` returns (y_d, v_d, a_d, j_d) [m, m/s, m/s^2, m/s^3]."""

    def __call__(self, t: float) -> State4: ...


# --- septic smoothstep -------------------------------------------------------------------------
# s(tau) = 35 tau^4 - 84 tau^5 + 70 tau^6 - 20 tau^7: s(0) = 0, s(1) = 1, and s', s'', s''' vanish
# at both ends (the lowest-order polynomial with that property), so blends built on it are C^3.

#: max |s'| (at tau = 1/2), max |s''| (at tau = (5 -+ sqrt 5)/10), max |s'''| (at tau = 1/2).
SMOOTHSTEP7_PEAKS: tuple[float, float, float] = (
    2.1875,
    420.0 * (0.5 - math.sqrt(5.0) / 10.0) ** 2 * (0.5 + math.sqrt(5.0) / 10.0) ** 2
    * (math.sqrt(5.0) / 5.0),
    52.5,
)


def smoothstep7(tau: float) -> State4:
    """Septic smoothstep s and its tau-derivatives (s, s', s'', s'''); clamped outside [0, 1]."""
    if tau <= 0.0:
        return 0.0, 0.0, 0.0, 0.0
    if tau >= 1.0:
        return 1.0, 0.0, 0.0, 0.0
    t2 = tau * tau
    s = t2 * t2 * (35.0 + tau * (-84.0 + tau * (70.0 - 20.0 * tau)))
    w = tau * (1.0 - tau)
    s1 = 140.0 * w * w * w
    s2 = 420.0 * w * w * (1.0 - 2.0 * tau)
    s3 = tau * (840.0 + tau * (-5040.0 + tau * (8400.0 - 4200.0 * tau)))
    return s, s1, s2, s3


# --- sine ----------------------------------------------------------------------------------------


class PaperSine:
    """y_d = offset + amplitude*sin(omega*t); the paper's reference is 0.01*sin(10 t) (sec. 4).

    At t = 0 it demands v = amplitude*omega (0.1 m/s for the paper's); wrap it in
    ``StartupBlend`` to start at rest.
    """

    __slots__ = ("amplitude", "offset", "omega")

    def __init__(self, amplitude: float = 0.01, omega: float = 10.0, offset: float = 0.0) -> None:
        self.amplitude = float(amplitude)
        self.omega = float(omega)
        self.offset = float(offset)

    def __call__(self, t: float) -> State4:
        w = self.omega
        aw = self.amplitude * w
        s = math.sin(w * t)
        c = math.cos(w * t)
        return self.offset + self.amplitude * s, aw * c, -aw * w * s, -aw * w * w * c


# --- point-to-point ------------------------------------------------------------------------------


class PointToPoint:
    """Septic smoothstep move from y0 to y1 over [t0, t0 + duration], at rest outside it.

    Peaks: |v| = 2.1875*D/T, |a| = 7.513*D/T^2, |j| = 52.5*D/T^3 with D = |y1 - y0|
    (see ``SMOOTHSTEP7_PEAKS`` and ``min_duration``).
    """

    __slots__ = ("duration", "t0", "y0", "y1")

    def __init__(self, y0: float, y1: float, duration: float, t0: float = 0.0) -> None:
        if not duration > 0.0:
            raise ValueError(f"duration must be > 0, got {duration}")
        self.y0 = float(y0)
        self.y1 = float(y1)
        self.duration = float(duration)
        self.t0 = float(t0)

    @property
    def t_end(self) -> float:
        """Time at which the move is complete [s]."""
        return self.t0 + self.duration

    @staticmethod
    def min_duration(
        distance: float, v_max: float = math.inf, a_max: float = math.inf, j_max: float = math.inf
    ) -> float:
        """Shortest T for which a septic move over ``distance`` respects the given peak limits."""
        d = abs(distance)
        pv, pa, pj = SMOOTHSTEP7_PEAKS
        return max(pv * d / v_max, math.sqrt(pa * d / a_max), (pj * d / j_max) ** (1.0 / 3.0))

    def __call__(self, t: float) -> State4:
        T = self.duration
        s, s1, s2, s3 = smoothstep7((t - self.t0) / T)
        dy = self.y1 - self.y0
        return self.y0 + dy * s, dy * s1 / T, dy * s2 / (T * T), dy * s3 / (T * T * T)


class MoveSequence:
    """Septic moves with dwells: from y0, each move is (target, duration[, dwell after]).

    The first move starts at t0; each next move starts after the previous move and its dwell.
    Joins are at rest (v = a = j = 0), so the sequence is C^3. Holds the last target afterwards.
    """

    __slots__ = ("_moves", "_starts", "t_end", "y0")

    def __init__(
        self, y0: float, moves: Sequence[Sequence[float]], t0: float = 0.0
    ) -> None:
        if len(moves) == 0:
            raise ValueError("moves must not be empty")
        self.y0 = float(y0)
        self._moves: list[PointToPoint] = []
        self._starts: list[float] = []
        t, y = float(t0), self.y0
        for i, mv in enumerate(moves):
            if len(mv) not in (2, 3):
                raise ValueError(f"move {i}: expected (target, duration[, dwell]), got {mv!r}")
            target, dur = float(mv[0]), float(mv[1])
            dwell = float(mv[2]) if len(mv) == 3 else 0.0
            if dwell < 0.0:
                raise ValueError(f"move {i}: dwell must be >= 0, got {dwell}")
            self._moves.append(PointToPoint(y, target, dur, t))
            self._starts.append(t)
            t += dur + dwell
            y = target
        self.t_end = t

    def __call__(self, t: float) -> State4:
        i = bisect_right(self._starts, t) - 1
        if i < 0:
            return self.y0, 0.0, 0.0, 0.0
        return self._moves[i](t)


# --- multi-sine ----------------------------------------------------------------------------------


def schroeder_phases(amplitudes: Sequence[float]) -> list[float]:
    """Schroeder (1970) low-crest-factor phases for harmonics with the given amplitudes.

    phi_k = -2*pi * sum_{i<k} (k - i) * p_i with p_i = A_i^2 / sum A^2 (k, i in 0..N-1); for a
    flat spectrum this is the familiar -pi*k*(k-1)/N up to a linear phase.
    """
    a2 = [float(a) ** 2 for a in amplitudes]
    tot = sum(a2)
    if tot <= 0.0:
        return [0.0] * len(a2)
    p = [x / tot for x in a2]
    return [-2.0 * math.pi * sum((k - i) * p[i] for i in range(k)) for k in range(len(p))]


class MultiSine:
    """y = offset + sum_k A_k*sin(2*pi*f0*n_k*t + phi_k), for identification.

    Harmonics ``n_k`` of ``base_hz`` make it periodic (period 1/f0), so the peaks of |y - offset|,
    |v|, |a|, |j| are bounded rigorously at setup: the maximum over a grid of one period plus the
    Lipschitz margin h/2*sum|A_k|*w_k^(m+1). The guard then scales all amplitudes by
    ``scale <= 1`` so that every bound is within its limit. ``amplitudes=None`` means equal
    velocity amplitude per harmonic (A_k ~ 1/w_k), normalised so the binding limit is met
    (then ``scale`` may exceed 1; at least one limit must be finite). ``phases=None``: Schroeder.
    Attributes ``amplitudes``, ``phases``, ``scale`` and ``peaks`` (the bounds after scaling)
    are for logging. It is moving at t = 0: wrap it in ``StartupBlend``.
    """

    __slots__ = ("_comp", "amplitudes", "base_hz", "harmonics", "offset", "peaks", "phases",
                 "scale")

    def __init__(
        self,
        base_hz: float = 0.5,
        harmonics: Sequence[int] = (1, 2, 4, 8, 16, 32),
        amplitudes: float | Sequence[float] | None = None,
        phases: Sequence[float] | None = None,
        offset: float = 0.0,
        y_max: float = 0.05,
        v_max: float = 0.1,
        a_max: float = 3.0,
        j_max: float = math.inf,
    ) -> None:
        if not base_hz > 0.0:
            raise ValueError(f"base_hz must be > 0, got {base_hz}")
        harm = [int(n) for n in harmonics]
        if not harm or min(harm) < 1 or len(set(harm)) != len(harm):
            raise ValueError(f"harmonics must be distinct integers >= 1, got {harmonics!r}")
        omegas = np.array([2.0 * math.pi * base_hz * n for n in harm])
        normalise = amplitudes is None
        if amplitudes is None:
            amp = 1.0 / omegas
        elif isinstance(amplitudes, int | float):
            amp = np.full(len(harm), float(amplitudes))
        else:
            amp = np.array([float(a) for a in amplitudes])
            if amp.shape != omegas.shape:
                raise ValueError("amplitudes must match harmonics in length")
        if phases is None:
            ph = np.array(schroeder_phases(amp))
        else:
            ph = np.array([float(p) for p in phases])
            if ph.shape != omegas.shape:
                raise ValueError("phases must match harmonics in length")
        limits = np.array([y_max, v_max, a_max, j_max], dtype=float)
        if np.any(limits <= 0.0):
            raise ValueError("limits must be > 0")
        bounds = self._peak_bounds(amp, omegas, ph, 1.0 / base_hz)
        ratio = limits / bounds
        scale = float(np.min(ratio))
        if not normalise:
            scale = min(1.0, scale)
        elif not math.isfinite(scale):
            raise ValueError("amplitudes=None needs at least one finite limit")
        self.base_hz = float(base_hz)
        self.harmonics = tuple(harm)
        self.offset = float(offset)
        self.scale = scale
        self.amplitudes = tuple(float(a) * scale for a in amp)
        self.phases = tuple(float(p) for p in ph)
        self.peaks = tuple(float(b) * scale for b in bounds)
        self._comp = tuple(
            (a, float(w), p) for a, w, p in zip(self.amplitudes, omegas, self.phases, strict=True)
        )

    @staticmethod
    def _peak_bounds(amp: np.ndarray, omegas: np.ndarray, ph: np.ndarray, period: float
                     ) -> np.ndarray:
        """Upper bounds on max |y - offset|, |v|, |a|, |j| over all t (one period suffices)."""
        n = int(min(2**18, max(4096, 64 * omegas.max() * period / (2.0 * math.pi))))
        h = period / n
        t = np.arange(n) * h
        arg = np.outer(t, omegas) + ph
        s, c = np.sin(arg), np.cos(arg)
        out = np.empty(4)
        for m, base in enumerate((s, c, -s, -c)):
            grid_max = np.abs(base @ (amp * omegas**m)).max()
            lipschitz = np.sum(np.abs(amp) * omegas ** (m + 1))
            out[m] = grid_max + 0.5 * h * lipschitz
        return out

    def __call__(self, t: float) -> State4:
        y = v = a = j = 0.0
        for amp, w, ph in self._comp:
            s = math.sin(w * t + ph)
            c = math.cos(w * t + ph)
            aw = amp * w
            y += amp * s
            v += aw * c
            a -= aw * w * s
            j -= aw * w * w * c
        return self.offset + y, v, a, j


# --- waypoints -----------------------------------------------------------------------------------

# Septic Hermite on tau in [0, 1]: coefficients b = _HERMITE7 @ D with D = tau-derivatives
# (order 0..3) at tau = 0, then the same at tau = 1.
_A = np.zeros((8, 8))
for _m in range(4):
    _A[_m, _m] = math.factorial(_m)
    for _k in range(_m, 8):
        _A[4 + _m, _k] = math.factorial(_k) / math.factorial(_k - _m)
_HERMITE7 = np.linalg.inv(_A)
# Rows giving the m-th tau-derivative (m = 4, 5, 6) of the septic at tau = 0 and at tau = 1.
_E0 = np.array([[math.factorial(m) if k == m else 0.0 for k in range(8)] for m in (4, 5, 6)])
_E1 = np.array([[math.factorial(k) / math.factorial(k - m) if k >= m else 0.0 for k in range(8)]
                for m in (4, 5, 6)])


def _spline_knots(h: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(v, a, j) at the knots of the septic interpolating spline clamped at rest at both ends.

    Septic Hermite segments are C^3 by construction; requiring continuous 4th, 5th, 6th
    derivatives at each interior knot gives a block-tridiagonal system (3x3 blocks) in the
    interior knot data, solved by block elimination. Unknowns are scaled by the mean spacing.
    """
    n = len(h)
    out = np.zeros((n + 1, 3))
    if n < 2:
        return out
    hs = float(np.mean(h))
    q = np.arange(1, 4)
    orders = np.arange(4, 7)
    gl = (_E1 @ _HERMITE7)[None, :, :] * ((hs / h[:-1])[:, None] ** orders)[:, :, None]
    gr = (_E0 @ _HERMITE7)[None, :, :] * ((hs / h[1:])[:, None] ** orders)[:, :, None]
    sl = (h[:-1, None] / hs) ** q  # w = (hs v, hs^2 a, hs^3 j) -> tau-derivatives
    sr = (h[1:, None] / hs) ** q
    low = gl[:, :, 1:4] * sl[:, None, :]
    diag = gl[:, :, 5:8] * sl[:, None, :] - gr[:, :, 1:4] * sr[:, None, :]
    up = -gr[:, :, 5:8] * sr[:, None, :]
    rhs = -(gl[:, :, 0] * y[:-2, None] + (gl[:, :, 4] - gr[:, :, 0]) * y[1:-1, None]
            - gr[:, :, 4] * y[2:, None])
    m = n - 1
    for k in range(1, m):  # block forward elimination
        w = np.linalg.solve(diag[k - 1].T, low[k].T).T
        diag[k] -= w @ up[k - 1]
        rhs[k] -= w @ rhs[k - 1]
    z = np.zeros((m, 3))
    z[-1] = np.linalg.solve(diag[-1], rhs[-1])
    for k in range(m - 2, -1, -1):
        z[k] = np.linalg.solve(diag[k], rhs[k] - up[k] @ z[k + 1])
    out[1:n] = z / hs**q
    return out


class Waypoints:
    """C^3 interpolation through (times[i], positions[i]) by septic Hermite segments.

    Each segment is the 7th-order polynomial matching y, v, a, j at both of its knots, so the
    curve passes exactly through every point and is C^3. The first and last knots are at rest
    (v = a = j = 0); before/after them the reference holds the end positions. Knot data:

    - ``method="spline"`` (default): the septic interpolating spline (C^6 inside), clamped at
      rest at both ends. Accurate on smooth or densely sampled profiles (sine, 20 points per
      period: jerk error < 1e-6 relative away from the ends). The rest clamp distorts a profile
      that is still moving at its first/last point over the ~20 nearest points (pad with rest
      samples). Like any interpolating spline it overshoots between sparse points with abrupt
      changes (0, 0, 1, 1 at 1 s spacing dips to -0.1).
    - ``method="stop"``: v = a = j = 0 at every point, i.e. each segment is a septic smoothstep
      (as ``PointToPoint``): never leaves [y_i, y_i+1] on a segment, peaks 2.19*dy/h,
      7.51*dy/h^2, 52.5*dy/h^3. For sparse ramp-and-hold schedules.
      (A local PCHIP-style choice of v, a, j was tried and dropped: limiting v to 0 at extrema
      makes a and j badly wrong on smooth data, e.g. 160 % acceleration error on a sine.)

    Evaluation is a bisection plus Horner in plain floats.
    """

    __slots__ = ("_coef", "_times", "_y_first", "_y_last", "method", "t_end", "t_start")

    def __init__(
        self, times: Sequence[float], positions: Sequence[float], method: str = "spline"
    ) -> None:
        t = np.array([float(x) for x in times])
        y = np.array([float(x) for x in positions])
        if len(t) != len(y) or len(t) < 2:
            raise ValueError("need at least two (time, position) points of equal count")
        h = np.diff(t)
        if not np.all(h > 0.0):
            raise ValueError("times must be strictly increasing")
        if method == "spline":
            knots = _spline_knots(h, y)
        elif method == "stop":
            knots = np.zeros((len(t), 3))
        else:
            raise ValueError(f"unknown method {method!r}; valid: spline, stop")
        hp = h[:, None] ** np.arange(4)  # tau-derivative = h^m * time-derivative
        start = np.column_stack([np.zeros(len(h)), knots[:-1]]) * hp  # Y(0) = 0: relative to
        end = np.column_stack([np.diff(y), knots[1:]]) * hp  # y_i, so a flat stretch is exact
        b = np.column_stack([start, end]) @ _HERMITE7.T  # (n, 8) tau-coefficients
        b[:, 0] = y[:-1]
        c = b / h[:, None] ** np.arange(8)  # coefficients in local seconds
        dc = c[:, 1:] * np.arange(1, 8)
        ddc = dc[:, 1:] * np.arange(1, 7)
        dddc = ddc[:, 1:] * np.arange(1, 6)
        self._coef = [tuple(float(x) for x in row) for row in np.column_stack([c, dc, ddc, dddc])]
        self._times = [float(x) for x in t]
        self._y_first = float(y[0])
        self._y_last = float(y[-1])
        self.method = method
        self.t_start = self._times[0]
        self.t_end = self._times[-1]

    def __call__(self, t: float) -> State4:
        times = self._times
        if t <= times[0]:
            return self._y_first, 0.0, 0.0, 0.0
        if t >= times[-1]:
            return self._y_last, 0.0, 0.0, 0.0
        i = bisect_right(times, t) - 1
        s = t - times[i]
        (y0, y1, y2, y3, y4, y5, y6, y7, v0, v1, v2, v3, v4, v5, v6,
         a0, a1, a2, a3, a4, a5, j0, j1, j2, j3, j4) = self._coef[i]
        y = y0 + s * (y1 + s * (y2 + s * (y3 + s * (y4 + s * (y5 + s * (y6 + s * y7))))))
        v = v0 + s * (v1 + s * (v2 + s * (v3 + s * (v4 + s * (v5 + s * v6)))))
        a = a0 + s * (a1 + s * (a2 + s * (a3 + s * (a4 + s * a5))))
        j = j0 + s * (j1 + s * (j2 + s * (j3 + s * j4)))
        return y, v, a, j


# --- startup blend -------------------------------------------------------------------------------


class StartupBlend:
    """Start at the measured y0 at rest and blend into ``traj`` by t0 + duration.

    y = y0 + s*(r - y0) with s the septic smoothstep of tau = (t - t0)/duration, so (product
    rule) v = s'(r - y0) + s r_v, a = s''(r - y0) + 2 s' r_v + s r_a,
    j = s'''(r - y0) + 3 s'' r_v + 3 s' r_a + s r_j (s-derivatives in time). At t0: (y0, 0, 0, 0);
    from t0 + duration on: exactly ``traj(t)``; C^3 throughout. The blend adds up to
    2.19*|r - y0|/duration to the velocity, so pick duration for the expected offset.
    """

    __slots__ = ("duration", "t0", "traj", "y0")

    def __init__(self, traj: Callable[[float], State4], y0: float, duration: float,
                 t0: float = 0.0) -> None:
        if not duration > 0.0:
            raise ValueError(f"duration must be > 0, got {duration}")
        self.traj = traj
        self.y0 = float(y0)
        self.duration = float(duration)
        self.t0 = float(t0)

    def __call__(self, t: float) -> State4:
        tau = (t - self.t0) / self.duration
        if tau >= 1.0:
            return self.traj(t)
        if tau <= 0.0:
            return self.y0, 0.0, 0.0, 0.0
        r, rv, ra, rj = self.traj(t)
        T = self.duration
        s, s1, s2, s3 = smoothstep7(tau)
        s1 /= T
        s2 /= T * T
        s3 /= T * T * T
        dr = r - self.y0
        return (
            self.y0 + s * dr,
            s1 * dr + s * rv,
            s2 * dr + 2.0 * s1 * rv + s * ra,
            s3 * dr + 3.0 * s2 * rv + 3.0 * s1 * ra + s * rj,
        )


# --- factory -------------------------------------------------------------------------------------


def _point_to_point(
    y0: float = 0.0,
    y1: float | None = None,
    duration: float = 1.0,
    t0: float = 0.0,
    moves: Sequence[Sequence[float]] | None = None,
) -> PointToPoint | MoveSequence:
    """One move (y0 -> y1 in duration) or, with ``moves``, a ``MoveSequence`` from y0."""
    if moves is not None:
        if y1 is not None:
            raise ValueError("point-to-point: give either y1 or moves, not both")
        return MoveSequence(y0, moves, t0)
    if y1 is None:
        raise ValueError("point-to-point: needs y1 (with duration) or moves")
    return PointToPoint(y0, y1, duration, t0)


TRAJECTORIES: dict[str, Callable[..., Trajectory]] = {
    "paper-sine": PaperSine,
    "point-to-point": _point_to_point,
    "multisine": MultiSine,
    "waypoints": Waypoints,
}


def make_trajectory(name: str, **params: object) -> Trajectory:
    """Build a trajectory by name; unknown names or parameters raise ValueError listing the
    valid ones."""
    try:
        factory = TRAJECTORIES[name]
    except KeyError:
        raise ValueError(
            f"unknown trajectory {name!r}; valid: {', '.join(sorted(TRAJECTORIES))}"
        ) from None
    sig = inspect.signature(factory)
    try:
        sig.bind(**params)
    except TypeError as exc:
        valid = ", ".join(sig.parameters)
        raise ValueError(f"{name}: {exc}; valid parameters: {valid}") from None
    return factory(**params)
