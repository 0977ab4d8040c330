"""The paper's control model, eqs. (1)-(4) (equivalently eq. (6)), as a plant.

State (y, v, p1, p2). Ideal valve: the flow is eta*psi_j*u with u saturated at +-u_max
(eq. (3), x = Ksv*u folded into alpha); no block; constant supply ps and exhaust pt (eq. (4));
chambers per eq. (2) with V1 = V0 + S*y, V2 = V0 - S*y; load per eq. (1) with viscous b and
the smooth dry friction h = Fc*tanh(v/v_tanh) (the paper: "a tanh instead of the sign").
Horizontal by default (gravity = 0 in eq. (1)).

Deviations, each only active outside the paper's domain:
- end stops at +-l/2 (the paper states |y| <= l/2; without them V2 -> 0 at y = c);
- the cavitation floor of ``sim_bus.plant`` (eq. (4) is undefined for p_j outside (5)).
"""

from __future__ import annotations

import math
from math import sqrt, tanh

from sim_bus.integrator import (
    CROSSING_GAIN,
    Derivative,
    PlantBase,
    Rates,
    State,
    cylinder_constants,
    end_stop_force,
)
from sim_bus.params import PlantParams

# The ideal orifice's dQ/dp is infinite at dp = 0 (eq. (4)), which happens where (5) fails (a
# chamber at ps or pt, e.g. on an end stop with the valve open). The guard evaluates it at
# |dp| >= 0.1 bar: this bounds the split there (<= 7 micro-steps at 10 V) at the price of a
# spurious RK4 steady offset of that order (0.06-0.09 bar measured) in the pinned chamber.
GUARD_DP_MIN = 1.0e4  # Pa

# What the control model reads; set_param refuses the rest (they would silently do nothing).
CONTROL_MODEL_PARAMS = frozenset({
    "mass", "area", "dead_volume", "stroke", "eta", "alpha", "beta", "b", "gravity",
    "ps_nominal", "pt_nominal", "cavitation_pressure", "valve.u_max",
    "friction.coulomb", "friction.tanh_velocity", "end_stops.stiffness", "end_stops.damping",
    "sensors.position_resolution", "sensors.position_noise_std", "sensors.pressure_noise_std",
})


class ControlModelDerivative(Derivative):
    """The right-hand side of eqs. (1)-(4), every constant hoisted into ``_k`` at
    construction: ``rates(y, v, z1, z2, zs, zt, u, mode)`` -> (a, dz1, dz2, 0, 0, lam)
    (``sim_bus.integrator.Derivative``, the full model's signature).

    The valve input is the saturated command u; zs, zt (ps, pt) are constants (zero rates).
    lam: stiffness estimate [1/s]: chamber rate beta/V*dQ/dp (dQ/dp = eta*|u|*alpha^2/(2*|psi|),
    unbounded at the sqrt of eq. (4), so evaluated at |dp| >= GUARD_DP_MIN), friction.
    """

    def __init__(self, p: PlantParams) -> None:
        super().__init__()
        (inv_m, area, v0, beta, v_min, pcav, half, ks, cs, lam_stop, b, fc, vt, inv_vt,
         g_load) = cylinder_constants(p)
        eta, alpha = p.eta, p.alpha
        ga2 = 0.5 * eta * alpha * alpha
        s_min = alpha * math.sqrt(GUARD_DP_MIN)
        ps, pt = p.ps_nominal, p.pt_nominal
        self._k = (
            inv_m, area, v0, beta, v_min, eta, alpha, ga2, s_min, ps, pt, pcav, half, ks, cs,
            lam_stop, b, fc, vt, inv_vt, g_load, -half,
        )

    def rates(self, y: float, v: float, z1: float, z2: float, zs: float, zt: float, u: float,
              mode: int) -> Rates:
        (
            inv_m, area, v0, beta, v_min, eta, alpha, ga2, s_min, ps, pt, pcav, half, ks, cs,
            lam_stop, b, fc, vt, inv_vt, g_load, nhalf,
        ) = self._k  # nhalf = -half, negated once (the same float)
        p1 = z1 if z1 > pcav else pcav
        p2 = z2 if z2 > pcav else pcav
        # psi1, psi2 of eq. (4) (rac_core.model) inlined: the two calls were a third of f
        if u >= 0.0:
            d1, d2 = ps - p1, p2 - pt
        else:
            d1, d2 = p1 - pt, ps - p2
        s1 = alpha * (sqrt(d1) if d1 >= 0.0 else -sqrt(-d1))
        s2 = alpha * (sqrt(d2) if d2 >= 0.0 else -sqrt(-d2))
        q1 = eta * s1 * u  # eq. (3)
        q2 = -eta * s2 * u
        ay = area * y
        vol1 = v0 + ay  # eq. (2): V1 = V0 + S*y, V2 = V0 - S*y
        if vol1 < v_min:
            vol1 = v_min
        vol2 = v0 - ay
        if vol2 < v_min:
            vol2 = v_min
        sv = area * v
        bv1 = beta / vol1
        bv2 = beta / vol2
        dz1 = bv1 * (q1 - sv)  # eq. (2)
        dz2 = bv2 * (q2 + sv)
        th = tanh(v * inv_vt)
        ff = b * v + fc * th  # b*v + h(t), eq. (1)
        stop = y > half or y < nhalf
        fst = end_stop_force(y, v, half, ks, cs) if stop else 0.0
        a = (area * (p1 - p2) - ff + fst) * inv_m - g_load  # eq. (1)
        if not mode:
            return a, dz1, dz2, 0.0, 0.0, 0.0
        # stiffness estimate: friction slope and reversal, end stop, chambers (dQ/dp of eq. (3))
        lam = (fc * inv_vt * (1.0 - th * th) + b) * inv_m
        lc = CROSSING_GAIN * (a if a > 0.0 else -a) / ((v if v > 0.0 else -v) + vt)
        if lc > lam:
            lam = lc
        if stop and lam_stop > lam:
            lam = lam_stop
        if u != 0.0:
            au = ga2 * (u if u > 0.0 else -u)
            lc = bv1 * au / (s1 if s1 > s_min else (-s1 if s1 < -s_min else s_min))
            if lc > lam:
                lam = lc
            lc = bv2 * au / (s2 if s2 > s_min else (-s2 if s2 < -s_min else s_min))
            if lc > lam:
                lam = lc
        if mode == 1:
            return a, dz1, dz2, 0.0, 0.0, lam
        qs = q1 if u >= 0.0 else q2  # supply side of the valve
        qt = -q2 if u >= 0.0 else -q1
        void = 0.0
        if z1 < pcav:
            void += vol1 / beta * (pcav - z1)
        if z2 < pcav:
            void += vol2 / beta * (pcav - z2)
        self.detail = (p1, p2, ps, pt, q1, q2, qs, qt, 0.0, ff, fst, void)
        return a, dz1, dz2, 0.0, 0.0, lam


def make_derivative(p: PlantParams) -> ControlModelDerivative:
    """The control model's right-hand side for ``p`` (``ControlModelDerivative``)."""
    return ControlModelDerivative(p)


class ControlModelPlant(PlantBase):
    """The paper's control model (module docstring); implements ``sim_bus.plant.Plant``."""

    KIND = "control"
    IDEAL_VALVE = True
    DEFAULT_SUBSTEPS = 4  # from the convergence study in docs/plant.md
    SETTABLE = CONTROL_MODEL_PARAMS

    def _make_derivative(self, params: PlantParams) -> Derivative:
        return make_derivative(params)

    def _initial_state(self, y0: float) -> State:
        p = self._params
        ps, pt = p.ps_nominal, p.pt_nominal
        dp = p.mass * p.gravity / p.area  # holds a vertical load, if any
        pm = 0.5 * (ps + pt)
        return y0, 0.0, pm + 0.5 * dp, pm - 0.5 * dp, ps, pt

    def _retuned_state(self, state: State) -> State:
        """ps and pt are constants of this model: a new setting applies at once."""
        y, v, z1, z2, _, _ = state
        return y, v, z1, z2, self._params.ps_nominal, self._params.pt_nominal
