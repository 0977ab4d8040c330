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
the right instant. Plain floats; RK4, ``substeps`` per tick. Over a 3-tick horizon at
|u| <= 9.5 V, 1 sub-step is within 0.07 um and 0.008 bar of the control model (2: 0.004 um,
0.0004 bar), below the sensors' 1 um and 0.01 bar resolution; forward Euler needed 64
sub-steps for 0.01 bar.
"""

from __future__ import annotations

import math
from collections import deque

from .model import CylinderModel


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

    def last(self, due: float) -> tuple[float, float] | None:
        """The last command sent and the one acting at ``due`` (the valve instant it was
        for) when it arrived after ``due`` (late); None when on time or none was sent."""
        if not self._sent:
            return None
        arrival, u = self._sent[-1]
        if arrival > due + 1e-9:
            return u, self.applied(due)
        return None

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

    def __init__(self, model: CylinderModel, dt: float, substeps: int = 1) -> None:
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
        p1, p2, ps, pt = p
        # what the pressures do not explain (friction, load): held over the prediction
        d = a - (s_area * (p1 - p2) - b * v) / mass

        sqrt = math.sqrt
        s_m, b_m = s_area / mass, b / mass
        k_beta_s = beta * s_area
        h = self._h
        h2 = 0.5 * h
        h6 = h / 6.0
        for u in commands:  # classic RK4, command held over the tick (ZOH)
            # eqs. (1)-(3) written out in each stage, with psi1, psi2 of eq. (4) inlined (in
            # model.py they are functions): calls were half of this, the tick's largest part.
            # The active orifice drops of eq. (4) are e1 = c1 + g1*p1, e2 = c2 + g2*p2.
            if u >= 0.0:
                c1, g1, c2, g2 = ps, -1.0, -pt, 1.0
            else:
                c1, g1, c2, g2 = -pt, 1.0, ps, -1.0
            kq1 = beta * eta * alpha * u  # beta * eta * u * alpha * sqrt(drop), eqs. (2)-(4)
            kq2 = -kq1
            for _ in range(self.substeps):
                e1, e2 = c1 + g1 * p1, c2 + g2 * p2
                r1 = sqrt(e1) if e1 >= 0.0 else -sqrt(-e1)
                r2 = sqrt(e2) if e2 >= 0.0 else -sqrt(-e2)
                a1 = s_m * (p1 - p2) - b_m * v + d  # eq. (1)
                b1 = (kq1 * r1 - k_beta_s * v) / (v0 + s_area * y)  # eq. (2)
                c1_ = (kq2 * r2 + k_beta_s * v) / (v0 - s_area * y)
                y2, v2, q1, q2 = y + h2 * v, v + h2 * a1, p1 + h2 * b1, p2 + h2 * c1_
                e1, e2 = c1 + g1 * q1, c2 + g2 * q2
                r1 = sqrt(e1) if e1 >= 0.0 else -sqrt(-e1)
                r2 = sqrt(e2) if e2 >= 0.0 else -sqrt(-e2)
                a2 = s_m * (q1 - q2) - b_m * v2 + d
                b2 = (kq1 * r1 - k_beta_s * v2) / (v0 + s_area * y2)
                c2_ = (kq2 * r2 + k_beta_s * v2) / (v0 - s_area * y2)
                y3, v3, q1, q2 = y + h2 * v2, v + h2 * a2, p1 + h2 * b2, p2 + h2 * c2_
                e1, e2 = c1 + g1 * q1, c2 + g2 * q2
                r1 = sqrt(e1) if e1 >= 0.0 else -sqrt(-e1)
                r2 = sqrt(e2) if e2 >= 0.0 else -sqrt(-e2)
                a3 = s_m * (q1 - q2) - b_m * v3 + d
                b3 = (kq1 * r1 - k_beta_s * v3) / (v0 + s_area * y3)
                c3_ = (kq2 * r2 + k_beta_s * v3) / (v0 - s_area * y3)
                y4, v4, q1, q2 = y + h * v3, v + h * a3, p1 + h * b3, p2 + h * c3_
                e1, e2 = c1 + g1 * q1, c2 + g2 * q2
                r1 = sqrt(e1) if e1 >= 0.0 else -sqrt(-e1)
                r2 = sqrt(e2) if e2 >= 0.0 else -sqrt(-e2)
                a4 = s_m * (q1 - q2) - b_m * v4 + d
                b4 = (kq1 * r1 - k_beta_s * v4) / (v0 + s_area * y4)
                c4_ = (kq2 * r2 + k_beta_s * v4) / (v0 - s_area * y4)
                y += h6 * (v + 2.0 * (v2 + v3) + v4)
                v += h6 * (a1 + 2.0 * (a2 + a3) + a4)
                p1 += h6 * (b1 + 2.0 * (b2 + b3) + b4)
                p2 += h6 * (c1_ + 2.0 * (c2_ + c3_) + c4_)
        a = (s_area * (p1 - p2) - b * v) / mass + d
        if not (math.isfinite(p1) and math.isfinite(p2)):
            return x, p
        return (y, v, a), (p1, p2, ps, pt)
