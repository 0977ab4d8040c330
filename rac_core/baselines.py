"""Baseline controllers to compare the RAC against (same ``Controller`` interface).

- ``PidController``: PID on position with velocity and acceleration feed-forward, conditional
  integration anti-windup, optional flow-linearising velocity feed-forward (optionally net of
  a known series-pipe drop), optional acceleration feedback.
- The nominal (non-adaptive) law is ``RacController`` with ``adapt=False`` in ``rac.py``; it is
  not duplicated here.

Each implements ``rac_core.controller.Controller``. For the PID, the telemetry's sigma is the
position error e_y = y - y_d [m] (the paper's sign, eq. 11) and the rest is nan (it estimates
nothing).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

from .model import BAR, CylinderModel


def nominal_velocity_gain(
    model: CylinderModel, eta: float, ps: float = 70.0 * BAR, pt: float = 1.0 * BAR
) -> float:
    """Velocity feed-forward kff_v [V/(m/s)] of a centred, unloaded symmetric cylinder.

    With p1 = p2 = (ps + pt)/2 each orifice drops (ps - pt)/2, and eqs. (3)-(4) give
    S*v = eta*alpha*sqrt((ps - pt)/2)*u, so kff_v = S/(eta*alpha*sqrt((ps - pt)/2)).
    About 24.9 V/(m/s) with the rac-notes parameters (eta = 2.545e-7, 70/1 bar).
    """
    return model.area / (eta * model.alpha * math.sqrt((ps - pt) / 2.0))


@dataclass(frozen=True, slots=True)
class PidGains:
    """Gains of ``PidController``; e = y_d - y, e_v = v_d - v.

    u = kff_v*scale*v_d + kff_a*a_d + kp*e + ki*int(e) + kd*e_v + ka*e_a, saturated to +-u_max,
    with e_a = a_d - a and scale from ``velocity_ff_scale`` (1 unless flow_linearise or a
    block resistance is set).

    Attributes:
        kp: [V/m]. ki: [V/(m*s)]. kd: [V/(m/s)].
        ka: acceleration-error gain [V/(m/s^2)]: the classic acceleration (load-pressure)
            feedback that damps the hydraulic resonance; a is the estimator's pressure-derived
            acceleration. 0 (default) leaves it out.
        kff_v: velocity feed-forward [V/(m/s)] (see ``nominal_velocity_gain``).
        kff_a: acceleration feed-forward [V/(m/s^2)].
        u_max: command limit [V].
        flow_linearise: scale the velocity feed-forward by sqrt(nominal_drop/actual drop),
            the actual per-orifice drop ((ps - pt) - sign(v_d)*(p1 - p2))/2 from the measured
            pressures (matched orifices in series with the cylinder, eqs. 3-4).
            The pressures are low-passed (first order, ``drop_filter_tau``): fed back
            unfiltered, the load pressure raises the feed-forward gain in phase with the
            pressure swing and undamps the hydraulic mode (seen on the ideal-valve model of
            eq. 6: a ~140 Hz oscillation reaching 0.27 mm within 50 ms).
        nominal_drop: per-orifice drop at which kff_v holds [Pa] ((70 - 1)/2 bar by default).
        max_ff_scale: upper limit of that scale (a collapsing drop would demand unbounded u).
        drop_filter_tau: time constant of that low-pass [s], far slower than 1/omega_h.
        predict_valve_lag: the bench's delay predictor also predicts over the valve's lag
            ([predictor] valve_lag_ticks); False where kff_a leads the valve instead.
        block_laminar, block_turbulent: known resistance Rl [Pa*s/m^3], Rt [Pa*s^2/m^6] of a
            pipe (the intermediate block) in series with each orifice: its drop
            Rl*Q + Rt*Q^2 at the demanded flow Q = S*|v_d| is subtracted from the orifice drop
            (the measured one with flow_linearise, else nominal_drop), because the orifice only
            sees what the block leaves. 0 (default) leaves the feed-forward unchanged.

    Defaults are an untuned starting point: kp*v_per_volt ~ 100 rad/s position-loop crossover
    with the rac-notes valve (0.04 m/s per V), integral corner 10 rad/s, nominal kff_v. On the
    eq. (6) model (rac-notes parameters, paper sine, full state) they gave about 3 um RMS, and
    11 um with a 150 Hz valve added.
    """

    kp: float = 2500.0
    ki: float = 2.5e4
    kd: float = 0.0
    ka: float = 0.0
    kff_v: float = 24.9
    kff_a: float = 0.0
    u_max: float = 10.0
    flow_linearise: bool = False
    nominal_drop: float = 34.5 * BAR
    max_ff_scale: float = 3.0
    drop_filter_tau: float = 0.02
    block_laminar: float = 0.0
    block_turbulent: float = 0.0
    predict_valve_lag: bool = True

    def __post_init__(self) -> None:
        if not self.u_max > 0.0:
            raise ValueError(f"u_max must be > 0, got {self.u_max}")
        if not (self.nominal_drop > 0.0 and self.max_ff_scale >= 1.0
                and self.drop_filter_tau >= 0.0):
            raise ValueError("need nominal_drop > 0, max_ff_scale >= 1, drop_filter_tau >= 0")
        if not (self.block_laminar >= 0.0 and self.block_turbulent >= 0.0):
            raise ValueError("need block_laminar >= 0 and block_turbulent >= 0")


class PidController:
    """PID with feed-forward; anti-windup by conditional integration (clamping).

    The integral of e is frozen on a step whose unsaturated command (with the integral
    updated) exceeds u_max in magnitude *and* e has the same sign as that command, i.e. when
    integrating would push further into the limit. It keeps integrating when e pulls the
    command back, so it recovers as soon as the error reverses. Chosen over back-calculation
    because it has no extra gain to tune and never lets the integral grow while saturated.
    """

    PREDICTED: ClassVar[bool] = True  # rac_core.controller.Controller.PREDICTED
    skip_hold_s: ClassVar[float | None] = None  # Controller.skip_hold_s: the bench's hold

    __slots__ = ("_e", "_integral", "_load", "_supply", "_u_unsat", "gains", "hold_adaptation",
                 "missed_command",
                 "model")

    def __init__(self, gains: PidGains | None = None, model: CylinderModel | None = None) -> None:
        """``model`` is accepted for a uniform ``Controller(gains, model)`` construction; the
        PID law does not use it (the feed-forward gains are in ``gains``)."""
        self.gains = gains if gains is not None else PidGains()
        self.model = model if model is not None else CylinderModel()
        self.reset()

    def reset(self, y0: float = 0.0) -> None:
        """Clear the integral and the telemetry (y0 is not needed: the error is relative)."""
        self._integral = 0.0
        self._e = 0.0
        self._u_unsat = 0.0
        self._load = math.nan  # low-passed p1 - p2 [Pa]; starts at the first measurement
        self._supply = math.nan  # low-passed ps - pt [Pa]
        self.hold_adaptation = False  # the PID adapts nothing: set by the bench, ignored
        self.missed_command = 0.0  # set by the bench, ignored

    @property
    def predicts_valve_lag(self) -> bool:
        """rac_core.controller.Controller.predicts_valve_lag: as the gains say."""
        return self.gains.predict_valve_lag

    @property
    def integral(self) -> float:
        """int(e) dt [m*s]."""
        return self._integral

    @property
    def u_unsat(self) -> float:
        """Last command before saturation [V]."""
        return self._u_unsat

    def velocity_ff_scale(self, v_d: float, p: tuple[float, float, float, float],
                          dt: float = 0.0) -> float:
        """sqrt(nominal_drop/orifice drop) for the velocity feed-forward (1 if neither is on).

        With flow_linearise, drop = ((ps - pt) - sign(v_d)*(p1 - p2))/2 from low-passed
        p1 - p2 and ps - pt (the filter advances by dt, 0: evaluate only, and starts at the
        first measurement); else drop = nominal_drop. The block drop Rl*Q + Rt*Q^2 at
        Q = S*|v_d| is then subtracted. The scale is capped at max_ff_scale.
        """
        g = self.gains
        rl, rt = g.block_laminar, g.block_turbulent
        if g.flow_linearise:
            p1, p2, ps, pt = p
            load, supply = self._load, self._supply
            if load != load:
                load, supply = p1 - p2, ps - pt
            elif dt > 0.0:
                w = dt / (g.drop_filter_tau + dt)
                load += w * (p1 - p2 - load)
                supply += w * (ps - pt - supply)
            self._load, self._supply = load, supply
            drop = 0.5 * (supply - load) if v_d >= 0.0 else 0.5 * (supply + load)
        elif rl == 0.0 and rt == 0.0:
            return 1.0
        else:
            drop = g.nominal_drop
        if rl != 0.0 or rt != 0.0:
            q = self.model.area * abs(v_d)
            drop -= (rl + rt * q) * q
        lim = g.max_ff_scale
        if drop * lim * lim <= g.nominal_drop:
            return lim
        return math.sqrt(g.nominal_drop / drop)

    def update(
        self,
        ref: tuple[float, float, float, float],
        x: tuple[float, float, float],
        p: tuple[float, float, float, float],
        dt: float,
    ) -> float:
        """Valve command u [V] for reference (y_d, v_d, a_d, j_d), state (y, v, a), pressures."""
        g = self.gains
        y_d, v_d, a_d, _ = ref
        y, v, a = x
        e = y_d - y
        ff = g.kff_v * self.velocity_ff_scale(v_d, p, dt) * v_d + g.kff_a * a_d
        u_rest = ff + g.kp * e + g.kd * (v_d - v)
        if g.ka != 0.0:
            u_rest += g.ka * (a_d - a)
        i_new = self._integral + e * dt
        u = u_rest + g.ki * i_new
        if abs(u) > g.u_max and e * u > 0.0:  # integrating would wind up: freeze
            u = u_rest + g.ki * self._integral
        else:
            self._integral = i_new
        self._e = e
        self._u_unsat = u
        lim = g.u_max
        return lim if u > lim else (-lim if u < -lim else u)

    def telemetry(self) -> tuple[float, ...]:
        """``rac_core.controller.TELEMETRY``: e_y = y - y_d [m] as sigma, nan for the rest (the
        PID estimates nothing)."""
        nan = math.nan
        return -self._e, nan, nan, nan, nan, nan, nan, nan, nan, nan, nan

    def report(self) -> dict[str, float]:
        """Nothing of its own to report at the end of a run."""
        return {}

    def bounds(self) -> dict[str, tuple[float, float]]:
        """No adapted estimate: empty."""
        return {}
