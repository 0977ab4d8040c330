"""The robust adaptive controller (RAC) of the paper, sec. 3, with its typos fixed.

Per tick, with e = X - X_d (y, v, a) and the reference jerk j_d:

- sigma = k^3*int(e_y) + 3k^2*e_y + 3k*e_v + e_a                       (eq. 11)
- chi   = -j_d + 3k*e_a + 3k^2*e_v + k^3*e_y                           (eq. 12)
- u     = (c^2 - y^2)/(th1_hat*Psi) * (u1 + u2 + u3)                   (eq. 15)
  with u1 = -chi, u2 = 2*th2_hat*v/(c^2 - y^2) + th3_hat*a and the robust term
  u3 = -k1*sigma - (H/eps)*sigma  (the paper's "- H/eps" drops the sigma: a typo) or the
  smoothed u3 = -k1*sigma - H*sat(sigma/eps)
- th_hat_dot = Proj(Gamma*sigma*[Psi*u/(c^2 - y^2), -2v/(c^2 - y^2), -a])  (eqs. 17-19)

Plain floats throughout: this runs at 1 kHz.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

from rac_core.model import CylinderModel, big_psi, physical_from_theta

ROBUST_FORMS = ("linear", "sat")


@dataclass(frozen=True, slots=True)
class RacGains:
    """Design constants of the RAC.

    k [rad/s]: triple pole of (k + d/dt)^3 in eq. (11). k1 [1/s]: proportional robust gain.
    h [m/s^3]: H, the bound |d(t)| < H. eps [m/s^2]: boundary width on sigma.
    gamma1..3: adaptation gains Gamma_11, Gamma_22, Gamma_33 of eq. (17).
    robust: "linear" for -(H/eps)*sigma, "sat" for -H*sat(sigma/eps).
    u_max [V]: valve command saturation. adapt: False gives the nominal (fixed-theta) law.
    """

    k: float = 300.0
    k1: float = 200.0
    h: float = 3500.0
    eps: float = 35.0
    gamma1: float = 1.9e-5
    gamma2: float = 12.0
    gamma3: float = 0.07
    robust: str = "linear"
    u_max: float = 10.0
    adapt: bool = True

    def __post_init__(self) -> None:
        if self.robust not in ROBUST_FORMS:
            raise ValueError(f"robust must be one of {ROBUST_FORMS}, not {self.robust!r}")
        for name in ("k", "k1", "h", "eps", "u_max"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0")
        for name in ("gamma1", "gamma2", "gamma3"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"{name} must be >= 0")


@dataclass(frozen=True, slots=True)
class ThetaBounds:
    """[theta_min, theta_max] for each estimate, eq. (10); all > 0 so theta1_hat never hits 0."""

    lower: tuple[float, float, float]
    upper: tuple[float, float, float]

    def __post_init__(self) -> None:
        for i, (lo, hi) in enumerate(zip(self.lower, self.upper, strict=True), start=1):
            if not 0.0 < lo < hi:
                raise ValueError(f"theta{i} bounds need 0 < min < max, got [{lo}, {hi}]")

    @classmethod
    def around(cls, theta: tuple[float, float, float], low: float, high: float) -> ThetaBounds:
        """Bounds as factors of a reference theta, e.g. 0.3x to 3x."""
        return cls(tuple(low * t for t in theta), tuple(high * t for t in theta))  # type: ignore[arg-type]

    def contains(self, theta: tuple[float, float, float]) -> bool:
        return all(lo <= t <= hi for t, lo, hi in zip(theta, self.lower, self.upper, strict=True))


def project(theta: float, tau: float, lo: float, hi: float) -> float:
    """Discontinuous projection of eq. (18): stop the update that would leave [lo, hi]."""
    if (theta >= hi and tau > 0.0) or (theta <= lo and tau < 0.0):
        return 0.0
    return tau


class RacController:
    """The paper's RAC (eqs. 11-19), one call per sample (a ``rac_core.controller.Controller``).

    Discrete-time choices (each a deviation from the continuous-time paper, named here):
    - Integrals (int e_y, theta_hat) are forward-Euler over the given dt, and theta_hat is
      clipped to its bounds after the step: the Euler step could otherwise jump past a bound
      that the continuous projection (18) would have stopped at.
    - Anti-windup: int(e_y) is frozen while the command was saturated on the previous tick and
      e_y would drive it further into that limit (conditional integration); the paper has no
      saturation.
    - The adaptation uses the applied (saturated) u: that is the u the plant's theta1*Psi*u
      term of eq. (8) sees.
    - Psi is floored at psi_floor_frac of its centre value: eq. (15) divides by Psi, which only
      (5) keeps away from zero; a pressure outside the band must not blow the command up.
    - ``hold_adaptation`` lets the bench pause eq. (17) on ticks whose data is late or
      incomplete: adapting on a sample that does not match the plant drives theta_hat away.
    """

    PREDICTED: ClassVar[bool] = True  # rac_core.controller.Controller.PREDICTED
    predicts_valve_lag: ClassVar[bool] = True  # it cancels the stiffness: over the lag too
    skip_hold_s: ClassVar[float | None] = None  # Controller.skip_hold_s: the bench's hold

    def __init__(
        self,
        model: CylinderModel,
        gains: RacGains,
        bounds: ThetaBounds,
        theta0: tuple[float, float, float],
        *,
        psi_floor_frac: float = 0.05,
        ps_nominal: float = 70e5,
        pt_nominal: float = 1e5,
    ) -> None:
        if not bounds.contains(theta0):
            raise ValueError(f"initial theta {theta0} outside bounds {bounds}")
        self.model = model
        self.gains = gains
        self.theta_bounds = bounds
        self.theta0 = theta0
        c = model.c
        self._c = c
        self._c2 = c * c
        k = gains.k
        self._w0, self._w1, self._w2 = k**3, 3.0 * k * k, 3.0 * k  # eq. (12) omega_bar_i
        half = 0.5 * (ps_nominal - pt_nominal)
        self._psi_floor = psi_floor_frac * 2.0 * c * model.alpha * math.sqrt(half)
        self.reset()

    def reset(self, y0: float = 0.0) -> None:
        """Clear the integral, restore theta_hat to theta0."""
        self.int_e = 0.0
        self.th1, self.th2, self.th3 = self.theta0
        self.sigma = 0.0
        self.psi = 0.0
        self.u_unsat = 0.0
        self._sat = 0  # -1, 0, +1: which limit the last command hit
        self.hold_adaptation = False  # set by the bench while its data cannot be trusted
        self.missed_command = 0.0  # set by the bench, ignored (the paper's law)

    def update(
        self,
        ref: tuple[float, float, float, float],
        x: tuple[float, float, float],
        p: tuple[float, float, float, float],
        dt: float,
    ) -> float:
        """One control step: returns the saturated valve command u [V]."""
        g = self.gains
        yd, vd, ad, jd = ref
        y, v, a = x
        p1, p2, ps, pt = p
        ey = y - yd
        ev = v - vd
        ea = a - ad
        # Conditional integration (anti-windup): e_y > 0 pushes u down, e_y < 0 pushes it up.
        if not ((self._sat < 0 and ey > 0.0) or (self._sat > 0 and ey < 0.0)):
            self.int_e += ey * dt
        w0, w1, w2 = self._w0, self._w1, self._w2
        sigma = w0 * self.int_e + w1 * ey + w2 * ev + ea  # eq. (11)
        chi = -jd + w2 * ea + w1 * ev + w0 * ey  # eq. (12)
        c2y = self._c2 - y * y
        if c2y < 1e-6:  # |y| < l/2 < c keeps c^2 - y^2 > 0; guard against a wild sensor value
            c2y = 1e-6
        th1, th2, th3 = self.th1, self.th2, self.th3
        u1 = -chi
        u2 = 2.0 * th2 * v / c2y + th3 * a
        if g.robust == "linear":
            u3 = -(g.k1 + g.h / g.eps) * sigma  # eq. (15), corrected robust term
        else:
            s = sigma / g.eps
            u3 = -g.k1 * sigma - g.h * (1.0 if s > 1.0 else -1.0 if s < -1.0 else s)
        w = u1 + u2 + u3
        # sign(u) = sign(w) because th1_hat > 0 and Psi > 0 inside (5).
        psi = big_psi(y, p1, p2, ps, pt, w, self.model)
        if psi < self._psi_floor:
            psi = self._psi_floor
        u = c2y * w / (th1 * psi)  # eq. (15)
        self.u_unsat = u
        umax = g.u_max
        if u > umax:
            u, self._sat = umax, 1
        elif u < -umax:
            u, self._sat = -umax, -1
        else:
            self._sat = 0
        if g.adapt and not self.hold_adaptation:
            b = self.theta_bounds
            lo, hi = b.lower, b.upper
            tau1 = g.gamma1 * sigma * psi * u / c2y  # eq. (17)
            tau2 = -g.gamma2 * sigma * 2.0 * v / c2y
            tau3 = -g.gamma3 * sigma * a
            self.th1 = min(max(th1 + dt * project(th1, tau1, lo[0], hi[0]), lo[0]), hi[0])
            self.th2 = min(max(th2 + dt * project(th2, tau2, lo[1], hi[1]), lo[1]), hi[1])
            self.th3 = min(max(th3 + dt * project(th3, tau3, lo[2], hi[2]), lo[2]), hi[2])
        self.sigma = sigma
        self.psi = psi
        return u

    def telemetry(self) -> tuple[float, ...]:
        """``rac_core.controller.TELEMETRY``: sigma, theta1..3_hat and the physical eta, beta,
        b they stand for (``physical_from_theta``); the ARC's estimates are nan."""
        th1, th2, th3 = self.th1, self.th2, self.th3
        eta_h, beta_h, b_h = physical_from_theta(th1, th2, th3, self.model)
        nan = math.nan
        return self.sigma, th1, th2, th3, eta_h, beta_h, b_h, nan, nan, nan, nan

    def report(self) -> dict[str, float]:
        """Nothing of its own to report at the end of a run."""
        return {}

    def bounds(self) -> dict[str, tuple[float, float]]:
        """The projection box [theta_min, theta_max] of each theta_hat (eq. 10)."""
        lo, hi = self.theta_bounds.lower, self.theta_bounds.upper
        return {"th1": (lo[0], hi[0]), "th2": (lo[1], hi[1]), "th3": (lo[2], hi[2])}
