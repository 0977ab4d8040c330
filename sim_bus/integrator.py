"""The fixed-step integrator both plants share (``PlantBase``), and ``PlantTruth``.

Integration (both plants): the command u is held over each ``step(u, dt)`` (ZOH) and the
state is advanced by classical RK4 with ``n = ceil(dt / (1 ms / substeps))`` equal sub-steps.
The servo-valve spool (full model) is linear with a constant input over the step, so it is
propagated exactly (transition matrix ``spool_transition``) and only sampled by RK4.
A guard splits a sub-step into adaptive micro-steps when the derivative's estimate lambda
[1/s] gives ``lambda*h > STIFF_LIMIT``. lambda is the fastest local rate: chamber and supply
node decay (an open valve path near zero pressure drop, e.g. at an end stop; the sqrt of
eq. (4) in the ideal-valve model), the friction slope at v = 0, the end-stop contact, and the
rate at which a fast velocity reversal sweeps the tanh friction band. In normal tracking it
never fires; it is a deterministic function of the state, so runs stay reproducible.

State of the RK4 integrator: (y, v, z1, z2, zs, zt). z are "volume-equivalent pressures": the
physical pressure is ``max(z, cavitation_pressure)``; below the floor, z keeps integrating
eq. (2) unchanged and ``V/beta*(p_cav - z)`` is the vapour/air void volume. Mass is therefore
conserved exactly through cavitation (no clamping of the integrated state), and a pressure
used by the physics is never below the floor.

Everything on the per-step path is plain Python floats (numpy scalars cost about 5x).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

from sim_bus.params import ParamError, PlantParams
from sim_bus.sensors import SensorModel

STIFF_LIMIT = 2.0  # max lambda*h per RK4 step (RK4 is stable to 2.78 on the negative real axis)
MAX_SPLIT = 64  # smallest guarded step is h/MAX_SPLIT (bounds the cost of a stiff episode)
# Friction reversals: the tanh band (v_tanh = 0.5 mm/s) is crossed in microseconds under high
# acceleration; the derivative adds lambda_x = CROSSING_GAIN*|a|/(|v| + v_tanh), so near v = 0 a
# guarded step changes v by at most (|v| + v_tanh)*STIFF_LIMIT/CROSSING_GAIN (half of it).
CROSSING_GAIN = 2.0 * STIFF_LIMIT

State = tuple[float, float, float, float, float, float]  # (y, v, z1, z2, zs, zt)
Rates = tuple[float, float, float, float, float, float]  # (a, dz1, dz2, dzs, dzt, lam)


class Derivative:
    """A model's right-hand side: ``rates(y, v, z1, z2, zs, zt, x, mode)`` -> (a, dz1, dz2,
    dzs, dzt, lam).

    mode 0: lam = 0 (RK4 stages 2-4); mode 1: lam = stiffness estimate [1/s] for the guard
    (the fastest decay rate of the state, or the friction-reversal rate); mode 2: as 1, and
    ``detail`` then holds (p1, p2, ps, pt, q1, q2, q_supply, q_tank, q_leak, f_friction,
    f_stop, void_volume) for ``truth``. A class with typed float arguments and a fixed-size
    result rather than a closure: the native build calls it without boxing a float (the
    closure's boxed call was most of each of the 16 evaluations a simulated ms).
    Calling it gives ``rates`` as a tuple, in mode 2 followed by ``detail`` (18 values).
    """

    detail: tuple[float, ...]

    def __init__(self) -> None:
        self.detail = ()

    def rates(self, y: float, v: float, z1: float, z2: float, zs: float, zt: float, x: float,
              mode: int) -> Rates:
        raise NotImplementedError

    def __call__(self, y: float, v: float, z1: float, z2: float, zs: float, zt: float,
                 x: float, mode: int = 0) -> tuple[float, ...]:
        r = self.rates(y, v, z1, z2, zs, zt, x, mode)
        return r + self.detail if mode == 2 else r


class CountingDerivative(Derivative):
    """``inner`` that counts its evaluations in ``calls`` (the guard's cost, in tests)."""

    def __init__(self, inner: Derivative) -> None:
        super().__init__()
        self.inner = inner
        self.calls = 0

    def rates(self, y: float, v: float, z1: float, z2: float, zs: float, zt: float, x: float,
              mode: int) -> Rates:
        self.calls += 1
        r = self.inner.rates(y, v, z1, z2, zs, zt, x, mode)
        self.detail = self.inner.detail
        return r


@dataclass(frozen=True, slots=True)
class PlantTruth:
    """True plant state for logging [SI]; flows are into the chambers / out of the nodes.

    q1, q2: flow into chamber 1, 2 from the valve side (eq. (2)); q_supply: supply node into
    the valve; q_tank: valve into the return line; q_leak: across the piston, 1 -> 2;
    f_friction: total friction (opposes v); f_stop: end-stop force on the piston;
    void_volume: cavitation void in chambers and lines (0 in normal operation) [m^3].
    """

    t: float
    y: float
    v: float
    a: float
    p1: float
    p2: float
    ps: float
    pt: float
    spool: float
    q1: float
    q2: float
    q_supply: float
    q_tank: float
    q_leak: float
    f_friction: float
    f_stop: float
    void_volume: float


def spool_transition(omega: float, zeta: float, tau: float) -> tuple[float, float, float, float]:
    """Transition matrix over tau of e'' + 2*zeta*omega*e' + omega^2*e = 0, state (e, e').

    With e = x - u and u held constant this is the exact ZOH solution of the valve
    x'' = omega^2*(u - x) - 2*zeta*omega*x'. Returns (f11, f12, f21, f22).
    """
    s = zeta * omega
    disc = zeta * zeta - 1.0
    ex = math.exp(-s * tau)
    if abs(disc) < 1e-12:  # critically damped: sin(wd*tau)/wd -> tau
        c, sn = 1.0, tau
    elif disc < 0.0:
        wd = omega * math.sqrt(-disc)
        c, sn = math.cos(wd * tau), math.sin(wd * tau) / wd
    else:
        wd = omega * math.sqrt(disc)
        c, sn = math.cosh(wd * tau), math.sinh(wd * tau) / wd
    return ex * (c + s * sn), ex * sn, -omega * omega * ex * sn, ex * (c - s * sn)


def cylinder_constants(p: PlantParams) -> tuple[float, ...]:
    """The constants both models' right-hand sides hoist from the cylinder, its end stops and
    friction: (inv_m, area, v0, beta, v_min, pcav, half, ks, cs, lam_stop, b, fc, vt, inv_vt,
    g_load)."""
    inv_m = 1.0 / p.mass
    ks, cs = p.end_stops.stiffness, p.end_stops.damping
    vt = p.friction.tanh_velocity
    return (
        inv_m, p.area,
        p.cylinder().v0,  # V0 = VD + S*l/2, eq. (2)
        p.beta,
        0.1 * p.dead_volume,  # volume floor, reached only by unphysical stop penetration
        p.cavitation_pressure, 0.5 * p.stroke, ks, cs,
        math.sqrt(ks * inv_m) + cs * inv_m,  # the stops' stiffness estimate [1/s]
        p.b, p.friction.coulomb, vt, 1.0 / vt, p.gravity,
    )


def end_stop_force(y: float, v: float, half_stroke: float, stiffness: float,
                   damping: float) -> float:
    """Force of the end stops at +-half_stroke on the piston [N] (spring-damper, never pulls).

    The damper acts only in contact and the sum is clipped so the stop cannot hold the piston
    on rebound (a plain Kelvin-Voigt contact would be sticky).
    """
    if y > half_stroke:
        f = -stiffness * (y - half_stroke) - damping * v
        return f if f < 0.0 else 0.0
    if y < -half_stroke:
        f = stiffness * (-half_stroke - y) - damping * v
        return f if f > 0.0 else 0.0
    return 0.0


def rk4_step(
    f: Derivative, h: float, y: float, v: float, z1: float, z2: float, zs: float, zt: float,
    x0: float, xm: float, x1: float, k1: Rates,
) -> State:
    """One classical RK4 step of (y, v, z1, z2, zs, zt); x0, xm, x1: valve input at t, t+h/2, t+h.

    k1 is f at the start (already evaluated by the caller for the stiffness guard).
    """
    a1, c1, d1, s1, t1, _ = k1
    hh = 0.5 * h
    v2 = v + hh * a1
    a2, c2, d2, s2, t2, _ = f.rates(y + hh * v, v2, z1 + hh * c1, z2 + hh * d1,
                                    zs + hh * s1, zt + hh * t1, xm, 0)
    v3 = v + hh * a2
    a3, c3, d3, s3, t3, _ = f.rates(y + hh * v2, v3, z1 + hh * c2, z2 + hh * d2,
                                    zs + hh * s2, zt + hh * t2, xm, 0)
    v4 = v + h * a3
    a4, c4, d4, s4, t4, _ = f.rates(y + h * v3, v4, z1 + h * c3, z2 + h * d3, zs + h * s3,
                                    zt + h * t3, x1, 0)
    h6 = h / 6.0
    return (
        y + h6 * (v + 2.0 * (v2 + v3) + v4),
        v + h6 * (a1 + 2.0 * (a2 + a3) + a4),
        z1 + h6 * (c1 + 2.0 * (c2 + c3) + c4),
        z2 + h6 * (d1 + 2.0 * (d2 + d3) + d4),
        zs + h6 * (s1 + 2.0 * (s2 + s3) + s4),
        zt + h6 * (t1 + 2.0 * (t2 + t3) + t4),
    )


class PlantBase:
    """ZOH stepping, sensors, truth and ``set_param`` shared by the full and control models.

    Subclasses provide ``_make_derivative(params)``, ``_initial_state(y0)`` and the class
    attributes ``IDEAL_VALVE`` (spool == u) and ``DEFAULT_SUBSTEPS``; ``SETTABLE`` limits
    ``set_param`` to the parameters the model actually uses (None: every PlantParams name).
    """

    IDEAL_VALVE: ClassVar[bool] = False
    DEFAULT_SUBSTEPS: ClassVar[int] = 4
    SETTABLE: ClassVar[frozenset[str] | None] = None
    _state: State
    _f: Derivative
    KIND: ClassVar[str] = ""

    t: float

    def __init__(self, params: PlantParams | None = None, seed: int = 0,
                 substeps: int | None = None) -> None:
        self.substeps = self.DEFAULT_SUBSTEPS if substeps is None else int(substeps)
        if self.substeps < 1:
            raise ValueError(f"substeps must be >= 1, got {substeps}")
        self.sensors = SensorModel(seed=seed)
        self.params = params if params is not None else PlantParams()
        self.reset()

    # -- parameters -------------------------------------------------------------------------
    @property
    def params(self) -> PlantParams:
        """The true-plant parameters; assigning rebuilds the hoisted constants (state kept)."""
        return self._params

    @params.setter
    def params(self, params: PlantParams) -> None:
        if not isinstance(params, PlantParams):
            raise TypeError(f"params must be PlantParams, got {type(params).__name__}")
        self._params = params
        self._f = self._make_derivative(params)
        self._umax = params.valve.u_max
        self._pcav = params.cavitation_pressure
        self._omega = 2.0 * math.pi * params.valve.natural_frequency_hz
        self._zeta = params.valve.damping
        self._dt = -1.0  # forces the sub-step grid to be rebuilt on the next step
        self._grids: dict[float, tuple[int, float, tuple[float, float, float, float]]] = {}
        self.sensors.params = params.sensors
        if hasattr(self, "_state"):
            self._state = self._retuned_state(self._state)

    def set_param(self, name: str, value: float) -> None:
        """Change one parameter (dotted name, e.g. 'beta', 'friction.coulomb', 'block.scale').

        Takes effect from the next step; the state is kept. Raises ParamError for a name
        that does not exist or that this model does not use, or for a bad value.
        """
        if self.SETTABLE is not None and name not in self.SETTABLE:
            what = (f"parameter '{name}' is not used by the {self.KIND} model"
                    if name in PlantParams.param_names() else f"unknown parameter '{name}'")
            raise ParamError(f"{what} (settable: {', '.join(sorted(self.SETTABLE))})")
        self.params = self._params.with_value(name, value)

    # -- subclass hooks ---------------------------------------------------------------------
    def _make_derivative(self, params: PlantParams) -> Derivative:
        raise NotImplementedError

    def _initial_state(self, y0: float) -> State:
        raise NotImplementedError

    def _retuned_state(self, state: State) -> State:
        """State after a parameter change (default: unchanged; states evolve physically)."""
        return state

    # -- Plant API ----------------------------------------------------------------------------
    def reset(self, y0: float = 0.0) -> None:
        """At rest at y0 (|y0| <= l/2), pressures at equilibrium, spool centred, t = 0, sensors
        reseeded."""
        half = 0.5 * self._params.stroke
        if not -half <= y0 <= half:
            raise ValueError(f"y0 = {y0} m is outside the stroke +-{half} m")
        self._state = self._initial_state(float(y0))
        self._xs = 0.0
        self._xsd = 0.0
        self._u = 0.0
        self.t = 0.0
        self.sensors.reset()

    def _set_grid(self, dt: float) -> None:
        """The sub-step grid of a step of dt: n = ceil(dt / (1 ms / substeps)) equal sub-steps.

        Kept per dt (a tick split where its command changes takes two step lengths a tick).
        """
        grid = self._grids.get(dt)
        if grid is None:
            if not dt > 0.0 or not math.isfinite(dt):
                raise ValueError(f"dt must be positive and finite, got {dt}")
            n = max(1, math.ceil(dt * 1000.0 * self.substeps - 1e-9))
            h = dt / n
            phi = (0.0, 0.0, 0.0, 0.0) if self.IDEAL_VALVE else spool_transition(
                self._omega, self._zeta, 0.5 * h)
            grid = (n, h, phi)
            if len(self._grids) < 8:  # a few step lengths per run; never grows without bound
                self._grids[dt] = grid
        self._dt = dt
        self._n, self._h, self._phi = grid

    def step(self, u: float, dt: float) -> None:
        """Advance by dt [s] with the command u [V] held (saturated at +-u_max)."""
        u = float(u)
        if u != u:
            raise ValueError("command u is NaN")
        umax = self._umax
        numax = -umax  # negated once a step, not at each clamp
        if u > umax:
            u = umax
        elif u < numax:
            u = numax
        if dt != self._dt:
            self._set_grid(dt)
        f = self._f
        h = self._h
        f11, f12, f21, f22 = self._phi
        y, v, z1, z2, zs, zt = self._state
        e = 0.0 if self.IDEAL_VALVE else self._xs - u
        ed = self._xsd
        x0 = u + e
        x0 = umax if x0 > umax else (numax if x0 < numax else x0)
        for _ in range(self._n):
            em = f11 * e + f12 * ed
            edm = f21 * e + f22 * ed
            e1 = f11 * em + f12 * edm
            ed1 = f21 * em + f22 * edm
            xm = u + em
            xm = umax if xm > umax else (numax if xm < numax else xm)
            x1 = u + e1
            x1 = umax if x1 > umax else (numax if x1 < numax else x1)
            k1 = f.rates(y, v, z1, z2, zs, zt, x0, 1)
            if k1[5] * h > STIFF_LIMIT:
                y, v, z1, z2, zs, zt = self._split_step(k1, h, (y, v, z1, z2, zs, zt), u, e, ed)
            else:
                y, v, z1, z2, zs, zt = rk4_step(f, h, y, v, z1, z2, zs, zt, x0, xm, x1, k1)
            e, ed, x0 = e1, ed1, x1
        self._state = (y, v, z1, z2, zs, zt)
        self._xs = u + e
        self._xsd = ed
        self._u = u
        self.t += dt

    def _split_step(self, k1: Rates, h: float, state: tuple[float, ...], u: float,
                    e: float, ed: float) -> State:
        """The guard: sub-step h as adaptive RK4 micro-steps of STIFF_LIMIT/lambda (>= h/MAX_SPLIT).

        lambda is re-evaluated at every micro-step (its k1 is needed anyway); the spool stays
        exact. The last micro-step lands exactly on the end of the sub-step.
        """
        f = self._f
        umax = self._umax
        h_min = h / MAX_SPLIT
        y, v, z1, z2, zs, zt = state
        x0 = min(umax, max(-umax, u + e))
        kk = k1
        rem = h
        while True:
            hm = STIFF_LIMIT / kk[5] if kk[5] * h_min < STIFF_LIMIT else h_min
            last = hm >= rem
            if last:
                hm = rem
            elif hm > 0.5 * rem:
                hm = 0.5 * rem  # two halves rather than a sliver at the end
            f11, f12, f21, f22 = ((0.0, 0.0, 0.0, 0.0) if self.IDEAL_VALVE
                                  else spool_transition(self._omega, self._zeta, 0.5 * hm))
            em, edm = f11 * e + f12 * ed, f21 * e + f22 * ed
            e, ed = f11 * em + f12 * edm, f21 * em + f22 * edm
            xm = min(umax, max(-umax, u + em))
            x1 = min(umax, max(-umax, u + e))
            y, v, z1, z2, zs, zt = rk4_step(f, hm, y, v, z1, z2, zs, zt, x0, xm, x1, kk)
            if last:
                return y, v, z1, z2, zs, zt
            rem -= hm
            x0 = x1
            kk = f.rates(y, v, z1, z2, zs, zt, x0, 1)

    def state(self) -> State:
        """The integrator's state (y, v, z1, z2, zs, zt) (z: volume-equivalent pressures)."""
        return self._state

    def set_state(self, state: State, spool: float = 0.0, spool_rate: float = 0.0) -> None:
        """Restart from ``state`` (y, v, p1, p2, ps, pt) and the spool (x, dx/dt) (multiple
        shooting: each segment of a fit starts from the measured state)."""
        y, v, z1, z2, zs, zt = state
        self._state = (float(y), float(v), float(z1), float(z2), float(zs), float(zt))
        self._xs = float(spool)
        self._xsd = float(spool_rate)

    def spool(self) -> float:
        """Effective spool position [V-equiv.], saturated at +-u_max (u for the ideal valve)."""
        if self.IDEAL_VALVE:
            return self._u
        return min(self._umax, max(-self._umax, self._xs))

    def measure(self) -> tuple[float, float, float, float, float]:
        """(y, p1, p2, ps, pt) through the seeded sensor model [m, Pa]."""
        y, _, z1, z2, zs, zt = self._state
        pc = self._pcav
        return self.sensors.measure(y, z1 if z1 > pc else pc, z2 if z2 > pc else pc,
                                    zs if zs > pc else pc, zt if zt > pc else pc)

    def truth(self) -> PlantTruth:
        """True state now; a (force balance, eq. (1)) and flows are evaluated at this state."""
        y, v, z1, z2, zs, zt = self._state
        x = self.spool()
        f = self._f
        a = f.rates(y, v, z1, z2, zs, zt, x, 2)[0]
        d = f.detail
        return PlantTruth(self.t, y, v, a, d[0], d[1], d[2], d[3], x, d[4], d[5], d[6], d[7],
                          d[8], d[9], d[10], d[11])
