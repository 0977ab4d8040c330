"""Transport-delay compensation: predict the state the next command will act on.

On the bus the command computed from the sample at t_k reaches the valve at the next sample
instant, so it acts one tick later than the paper's sampled-data loop assumes. The law cancels
the hydraulic stiffness (2*theta2*v/(c^2 - y^2), omega_h^2 ~ 1e6 s^-2) at the jerk level, and
with v one tick old that cancellation turns destabilising (at omega_h = 1000 rad/s a 1 ms delay
is a full radian of phase). This predictor integrates the design model (eqs. 1-4, with the
current estimates eta_hat, beta_hat, b_hat and the estimator's disturbance) over the delay
with the commands already sent, so the law sees the state at the instant its command will act
(a Smith-predictor-style compensation; not in the paper, which has no delay).

Plain floats; forward Euler over ``substeps`` per tick of the chamber pressures, eq. (2).
"""

from __future__ import annotations

import math
from collections import deque

from .model import CylinderModel, psi1, psi2


class StatePredictor:
    """Predict (y, v, a) and (p1, p2) ``delay_ticks`` ahead through the design model."""

    def __init__(self, model: CylinderModel, dt: float, delay_ticks: int, substeps: int = 8):
        if delay_ticks < 0:
            raise ValueError("delay_ticks must be >= 0")
        self.model = model
        self.dt = dt
        self.delay_ticks = delay_ticks
        self.substeps = substeps
        self._h = dt / substeps
        self._pending: deque[float] = deque([0.0] * delay_ticks, maxlen=max(delay_ticks, 1))

    def reset(self) -> None:
        self._pending = deque([0.0] * self.delay_ticks, maxlen=max(self.delay_ticks, 1))

    def push(self, u: float) -> None:
        """Record the command just sent (it acts after the delay)."""
        if self.delay_ticks:
            self._pending.append(u)

    def predict(
        self,
        x: tuple[float, float, float],
        p: tuple[float, float, float, float],
        eta: float,
        beta: float,
        b: float,
    ) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
        """State and pressures after the commands in flight; identity without delay."""
        if not self.delay_ticks:
            return x, p
        m = self.model
        s_area, mass, v0, alpha = m.area, m.mass, m.v0, m.alpha
        y, v, a = x
        p1, p2, pp, pt = p
        # what the pressures do not explain (friction, load): held over the prediction
        d = a - (s_area * (p1 - p2) - b * v) / mass
        h = self._h
        for u in self._pending:
            for _ in range(self.substeps):
                q1 = eta * psi1(p1, pp, pt, u, alpha) * u  # eq. (3)
                q2 = -eta * psi2(p2, pp, pt, u, alpha) * u
                dp1 = beta / (v0 + s_area * y) * (q1 - s_area * v)  # eq. (2)
                dp2 = beta / (v0 - s_area * y) * (q2 + s_area * v)
                acc = (s_area * (p1 - p2) - b * v) / mass + d  # eq. (1)
                y += h * v
                v += h * acc
                p1 += h * dp1
                p2 += h * dp2
        a = (s_area * (p1 - p2) - b * v) / mass + d
        if not (math.isfinite(p1) and math.isfinite(p2)):
            return x, p
        return (y, v, a), (p1, p2, pp, pt)
