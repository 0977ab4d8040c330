"""Velocity and acceleration from quantised position and noisy chamber pressures.

The bench measures y (1 um quantisation) and p1, p2 (0.05 bar noise) only, while the RAC needs
X = [y, v, a] (eqs. 11, 15, 17). A differentiator of y is too noisy (rac-notes), so this is the
small Kalman filter the notes suggest:

    state x = [y, v, d],   y' = v,   v' = a_p + d,   d' = w_d (random walk)
    input a_p = (S*(p1 - p2) - b_hat*v_hat)/M          (eq. 1 without h(t) and gravity)
    measurement y_meas = y + n_y

d absorbs what a_p misses: dry friction h(t)/M (eq. 1), gravity, load forces and b_hat error.
The transition is the exact discretisation for the step dt with a_p held over it (ZOH): it is
a triple integrator chain, so Phi = [[1, dt, dt^2/2], [0, 1, dt], [0, 0, 1]] and
G = [dt^2/2, dt, 0] exactly. Damping enters through a_p with the current v_hat (not through
Phi), so the gain does not depend on b_hat and ``set_damping`` is free. The gain is time-varying
(covariance propagated each step, 3x3 written out by hand in plain floats), so a changing dt
(real-time jitter) is handled exactly and the filter converges quickly after ``reset``.

Time between samples: ``update`` steps over the dt it is given, the time since the previous
sample (n + 1 ticks after n missed ones: stepped 1 ms instead, a ramp sampled one tick in five
reads five times as fast). When no new sample came, ``predict(dt)`` is the time update alone
(no measurement update); a sample repeated as if new would pull v_hat toward zero, and the
next one would jump it back. ``misfit`` says how well a sample fits a given step, for a caller
that does not know which instant a sample is of.

Output (y, v, a): the posterior y and v, and a = a_p + d_hat with a_p from the current
pressures and the posterior v. a therefore carries the pressure noise unfiltered
(sqrt(2)*S*sigma_p/M = 0.42 m/s^2 std with the defaults). It is not low-passed here because
that would add lag inside the RAC's loop; a caller that wants it smoother can filter it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .model import BAR, CylinderModel


@dataclass(frozen=True, slots=True)
class EstimatorParams:
    """Noise model of the state estimator (SI).

    Defaults follow the sensor spec (rac-notes): R = q^2/12 for the 1 um quantisation q
    (uniform rounding error), and the pressure noise mapped to acceleration through S/M.

    Attributes:
        position_resolution: position quantum q [m]; R = q^2/12.
        pressure_noise_std: per-chamber pressure noise std [Pa] (0.05 bar); the input noise on
            a_p has variance 2*(S*std/M)^2 per sample (two independent sensors).
        accel_psd: white acceleration model error besides the pressure noise
            [(m/s^2)^2 s] (valve/flow effects the pressures do not show, b_hat error).
        disturbance_psd: spectral density of the random walk of d [(m/s^2)^2/s]; sets how fast
            d follows friction reversals and load changes. With the default, d follows a
            30 N step (1.76 m/s^2) in about 5 ms (~15 % overshoot), and the steady d_hat noise
            is about 0.25 m/s^2 std at the default pressure noise.
        position_std0, velocity_std0, disturbance_std0: initial standard deviations after
            ``reset`` [m, m/s, m/s^2].
    """

    position_resolution: float = 1.0e-6
    pressure_noise_std: float = 0.05 * BAR
    accel_psd: float = 1.0e-4
    disturbance_psd: float = 1.0e2
    position_std0: float = 1.0e-6
    velocity_std0: float = 1.0e-2
    disturbance_std0: float = 3.0

    def __post_init__(self) -> None:
        if not self.position_resolution > 0.0:
            raise ValueError(f"position_resolution must be > 0, got {self.position_resolution}")
        for name in ("pressure_noise_std", "accel_psd", "disturbance_psd", "position_std0",
                     "velocity_std0", "disturbance_std0"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")

    @property
    def measurement_variance(self) -> float:
        """R = q^2/12 [m^2]."""
        return self.position_resolution**2 / 12.0

    def accel_noise_variance(self, model: CylinderModel) -> float:
        """Per-sample variance of a_p from the pressure noise, 2*(S*sigma_p/M)^2 [(m/s^2)^2]."""
        return 2.0 * (model.area * self.pressure_noise_std / model.mass) ** 2


class StateEstimator:
    """Kalman filter on [y, v, d] with the pressure-derived acceleration as input.

    ``update(y_meas, p1, p2, dt) -> (y, v, a)`` on every new sample, dt [s] since the previous
    call; ``predict(dt)`` when no new sample came (time update only).
    ``set_damping(b)`` [N*s/m] (e.g. theta3_hat*M from the RAC) changes the damping in a_p.
    ``dt`` at construction only pre-computes the process noise for that step.
    """

    __slots__ = (
        "_ap", "_b_over_m", "_d", "_dt", "_p00", "_p01", "_p02", "_p11", "_p12", "_p22",
        "_q00", "_q01", "_q02", "_q11", "_q12", "_q22", "_r", "_s_over_m", "_v", "_va", "_y",
        "model", "params",
    )

    def __init__(
        self,
        params: EstimatorParams | None = None,
        model: CylinderModel | None = None,
        dt: float | None = None,
        b_hat: float = 400.0,
    ) -> None:
        self.params = params if params is not None else EstimatorParams()
        self.model = model if model is not None else CylinderModel()
        self._s_over_m = self.model.area / self.model.mass
        self._b_over_m = float(b_hat) / self.model.mass
        self._r = self.params.measurement_variance
        self._va = self.params.accel_noise_variance(self.model)
        self._dt = math.nan
        self._q00 = self._q01 = self._q02 = self._q11 = self._q12 = self._q22 = 0.0
        if dt is not None:
            self._set_dt(float(dt))
        self.reset()

    # -- setup-path helpers -----------------------------------------------------------------

    def reset(self, y0: float = 0.0, v0: float = 0.0) -> None:
        """Restart at position y0 [m], velocity v0 [m/s], d = 0, initial covariance."""
        p = self.params
        self._y = float(y0)
        self._v = float(v0)
        self._d = 0.0
        self._ap = math.nan  # no previous input yet
        self._p00 = p.position_std0**2
        self._p11 = p.velocity_std0**2
        self._p22 = p.disturbance_std0**2
        self._p01 = self._p02 = self._p12 = 0.0

    def set_damping(self, b: float) -> None:
        """Viscous coefficient b_hat used in a_p [N*s/m]."""
        self._b_over_m = float(b) / self.model.mass


    @property
    def b_hat(self) -> float:
        """Viscous coefficient used in a_p [N*s/m]."""
        return self._b_over_m * self.model.mass

    @property
    def disturbance(self) -> float:
        """Current d_hat [m/s^2] (a - a_p): friction, load and model error per unit mass."""
        return self._d

    @property
    def std(self) -> tuple[float, float, float]:
        """Posterior standard deviations of (y, v, d) [m, m/s, m/s^2]."""
        return math.sqrt(self._p00), math.sqrt(self._p11), math.sqrt(self._p22)

    def _set_dt(self, h: float) -> None:
        """Process noise Q(h): ZOH pressure noise on a_p, white accel error, random walk of d."""
        va, qa, qd = self._va, self.params.accel_psd, self.params.disturbance_psd
        h2, h3 = h * h, h * h * h
        self._q00 = self._q00_over(h)
        self._q01 = va * h3 / 2.0 + qa * h2 / 2.0 + qd * h2 * h2 / 8.0
        self._q02 = qd * h3 / 6.0
        self._q11 = va * h2 + qa * h + qd * h3 / 3.0
        self._q12 = qd * h2 / 2.0
        self._q22 = qd * h
        self._dt = h

    def _q00_over(self, h: float) -> float:
        """Q(h)[0, 0], the position's process noise over h [s] (``_set_dt``)."""
        va, qa, qd = self._va, self.params.accel_psd, self.params.disturbance_psd
        h2, h3 = h * h, h * h * h
        return va * h2 * h2 / 4.0 + qa * h3 / 3.0 + qd * h2 * h3 / 20.0

    # -- per-sample path (plain floats) ------------------------------------------------------

    def predict(self, dt: float) -> tuple[float, float, float]:
        """Time update only, over dt [s]: no new sample came (the prior becomes the estimate).

        The held input a_p and d carry on over dt; the covariance grows. A later ``update``
        then steps only over the time since this call. Returns (y, v, a) as ``update``.
        """
        if self._ap != self._ap:
            raise RuntimeError("predict before the first update: no input a_p to hold yet")
        self._time_update(dt, self._ap)
        return self._y, self._v, self._ap + self._d

    def snapshot(self) -> tuple[float, ...]:
        """The filter's state and covariance, for ``restore`` (a caller that predicted on and
        then learns its next sample is of an earlier instant)."""
        return (self._y, self._v, self._d, self._ap, self._p00, self._p01, self._p02,
                self._p11, self._p12, self._p22)

    def restore(self, snap: tuple[float, ...]) -> None:
        """Back to a ``snapshot``."""
        (self._y, self._v, self._d, self._ap, self._p00, self._p01, self._p02,
         self._p11, self._p12, self._p22) = snap

    def misfit(self, y_meas: float, dt: float) -> float:
        """|y_meas - the position predicted dt [s] on| in standard deviations of the
        innovation there, sqrt(P00(dt) + R) with P(dt) the covariance predicted over dt (no
        state change): which instant a sample whose time is uncertain fits best. The
        posterior P00 alone is about 0.4 um: the velocity's uncertainty over the step
        (sqrt(P11)*dt, as large) then read as a misfit, and after a skipped tick a
        sample taken for the next instant locked the estimate a tick off."""
        ap = self._ap
        acc = (ap if ap == ap else 0.0) + self._d
        h, hh = dt, 0.5 * dt * dt
        r = y_meas - (self._y + h * self._v + hh * acc)
        # P00 of the time update over h, as ``_time_update`` forms it, not stored
        a00 = self._p00 + h * self._p01 + hh * self._p02
        a01 = self._p01 + h * self._p11 + hh * self._p12
        a02 = self._p02 + h * self._p12 + hh * self._p22
        s = a00 + h * a01 + hh * a02 + self._q00_over(h)
        return abs(r) / math.sqrt(s + self._r)

    def update(self, y_meas: float, p1: float, p2: float, dt: float) -> tuple[float, float, float]:
        """One predict/correct step over dt [s], the time since the previous new sample (or
        since ``predict``); returns (y, v, a) [m, m/s, m/s^2] (see module docstring)."""
        s_m, b_m = self._s_over_m, self._b_over_m
        ap = self._ap
        if ap != ap:  # first step after reset: no held input yet, use the current pressures
            ap = s_m * (p1 - p2) - b_m * self._v
        self._time_update(dt, ap)
        y, v, d = self._y, self._v, self._d
        p00, p01, p02 = self._p00, self._p01, self._p02
        p11, p12, p22 = self._p11, self._p12, self._p22
        # correct with y_meas (H = [1, 0, 0]); P -= P[:, 0] P[0, :] / s
        s = p00 + self._r
        k0, k1, k2 = p00 / s, p01 / s, p02 / s
        r = y_meas - y
        y += k0 * r
        v += k1 * r
        d += k2 * r
        self._p00 = p00 - k0 * p00
        self._p01 = p01 - k0 * p01
        self._p02 = p02 - k0 * p02
        self._p11 = p11 - k1 * p01
        self._p12 = p12 - k1 * p02
        self._p22 = p22 - k2 * p02
        ap = s_m * (p1 - p2) - b_m * v
        self._y, self._v, self._d, self._ap = y, v, d, ap
        return y, v, ap + d

    def _time_update(self, h: float, ap: float) -> None:
        """x = Phi x + G a_p and P = Phi P Phi' + Q over h [s] (module docstring)."""
        if h != self._dt:
            self._set_dt(h)
        hh = 0.5 * h * h
        acc = ap + self._d
        self._y += h * self._v + hh * acc
        self._v += h * acc
        p00, p01, p02 = self._p00, self._p01, self._p02
        p11, p12, p22 = self._p11, self._p12, self._p22
        a00 = p00 + h * p01 + hh * p02
        a01 = p01 + h * p11 + hh * p12
        a02 = p02 + h * p12 + hh * p22
        a11 = p11 + h * p12
        a12 = p12 + h * p22
        self._p00 = a00 + h * a01 + hh * a02 + self._q00
        self._p01 = a01 + h * a02 + self._q01
        self._p02 = a02 + self._q02
        self._p11 = a11 + h * a12 + self._q11
        self._p12 = a12 + self._q12
        self._p22 = p22 + self._q22
