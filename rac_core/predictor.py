"""Transport-delay compensation: predict the state the next command will act on.

On the bus the command computed from the sample at t_k reaches the valve at the next sample
instant, so it acts one tick later than the paper's sampled-data loop assumes. The law cancels
the hydraulic stiffness (2*theta2*v/(c^2 - y^2), omega_h^2 ~ 1e6 s^-2) at the jerk level, and
with v one tick old that cancellation turns destabilising (at omega_h = 1000 rad/s a 1 ms delay
is a full radian of phase). This predictor integrates the design model (eqs. 1-4, with the
current estimates eta_hat, beta_hat, b_hat and the estimator's disturbance) over the delay
with the commands already sent, so the law sees the state at the instant its command will act
(a Smith-predictor-style compensation; not in the paper, which has no delay).

Which commands act over the prediction follows from when they were sent and when the sample
was taken (:class:`CommandTimeline`), so a late sample or a late command still predicts to
the right instant. Plain floats; RK4, ``substeps`` per tick (2: 0.0004 bar and 0.01 um off
the exact control model over a tick; forward Euler needed 64 sub-steps for 0.01 bar).
"""

from __future__ import annotations

import math
from collections import deque

from .model import CylinderModel, psi1, psi2


class CommandTimeline:
    """Which command acts when: the valve side takes, at each of its sample instants, the
    newest command that has reached it. Times are plain numbers [s] on one clock (virtual
    time offline, the receive-timestamp clock on the bus)."""

    def __init__(self, dt: float, latency_s: float = 0.0, size: int = 16) -> None:
        self.dt = dt
        self.latency_s = latency_s
        self._sent: deque[tuple[float, float]] = deque(maxlen=size)  # (arrival time, u)

    def reset(self) -> None:
        self._sent.clear()

    def sent(self, t_send: float, u: float) -> None:
        self._sent.append((t_send + self.latency_s, u))

    def applied(self, t: float) -> float:
        """The command acting from valve instant t on (0 V before any arrived)."""
        for arrival, u in reversed(self._sent):
            if arrival <= t + 1e-9:
                return u
        return 0.0

    def ticks_until_acting(self, t_sample: float, t_now: float) -> int:
        """Valve instants after t_sample before a command sent at t_now acts (0: at once)."""
        return max(0, math.ceil((t_now + self.latency_s - t_sample) / self.dt - 1e-9))

    def horizon(self, t_sample: float, t_now: float, lag_ticks: int) -> list[float]:
        """The commands acting, tick by tick, from t_sample to where a new command acts,
        plus lag_ticks more in which the valve still answers the older ones (its lag)."""
        n = self.ticks_until_acting(t_sample, t_now)
        return [self.applied(t_sample + (j - lag_ticks) * self.dt) for j in range(n + lag_ticks)]


class StatePredictor:
    """Predict (y, v, a) and (p1, p2) over given commands through the design model."""

    def __init__(self, model: CylinderModel, dt: float, substeps: int = 2) -> None:
        self.model = model
        self.dt = dt
        self.substeps = substeps
        self._h = dt / substeps

    def predict(
        self,
        x: tuple[float, float, float],
        p: tuple[float, float, float, float],
        commands: list[float],
        eta: float,
        beta: float,
        b: float,
    ) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
        """State and pressures after one tick of each command; identity for no commands."""
        if not commands:
            return x, p
        m = self.model
        s_area, mass, v0, alpha = m.area, m.mass, m.v0, m.alpha
        y, v, a = x
        p1, p2, pp, pt = p
        # what the pressures do not explain (friction, load): held over the prediction
        d = a - (s_area * (p1 - p2) - b * v) / mass

        def f(y: float, v: float, p1: float, p2: float, u: float) -> tuple[float, ...]:
            q1 = eta * psi1(p1, pp, pt, u, alpha) * u  # eq. (3)
            q2 = -eta * psi2(p2, pp, pt, u, alpha) * u
            return (
                v,
                (s_area * (p1 - p2) - b * v) / mass + d,  # eq. (1)
                beta / (v0 + s_area * y) * (q1 - s_area * v),  # eq. (2)
                beta / (v0 - s_area * y) * (q2 + s_area * v),
            )

        h = self._h
        h2 = 0.5 * h
        for u in commands:  # classic RK4, command held over the tick (ZOH)
            for _ in range(self.substeps):
                k1 = f(y, v, p1, p2, u)
                k2 = f(y + h2 * k1[0], v + h2 * k1[1], p1 + h2 * k1[2], p2 + h2 * k1[3], u)
                k3 = f(y + h2 * k2[0], v + h2 * k2[1], p1 + h2 * k2[2], p2 + h2 * k2[3], u)
                k4 = f(y + h * k3[0], v + h * k3[1], p1 + h * k3[2], p2 + h * k3[3], u)
                y += h / 6.0 * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0])
                v += h / 6.0 * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1])
                p1 += h / 6.0 * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2])
                p2 += h / 6.0 * (k1[3] + 2.0 * (k2[3] + k3[3]) + k4[3])
        a = (s_area * (p1 - p2) - b * v) / mass + d
        if not (math.isfinite(p1) and math.isfinite(p2)):
            return x, p
        return (y, v, a), (p1, p2, pp, pt)
