"""The adaptive robust controller (ARC) for the real bench: a velocity-source backstepping law.

The paper's RAC (``rac.py``, eqs. 11-19) cancels the hydraulic stiffness at the jerk level and
has no block in its flow model (eq. 3): on the full plant it is 23x worse than a PID. This law
is built on the same design model (eqs. 1-4) with what the bench adds (docs/controller.md,
"The ARC"):

    M dv/dt  = S*PL - b*v - Fc*fs(v) + d               eq. (1), PL = p1 - p2
    fs(v) = (1 + r*exp(-(v/vs)^2))*tanh(v/v_sf)       Coulomb with the static peak r = Fs/Fc - 1
    C dPL/dt = QL - S*v,   C = V1*V2/((V1 + V2)*beta)   eq. (2) with the load flow QL

- Step 1: e = y - y_d, eps = k1*e + ki*int(e), desired velocity ve = v_d - eps.
- Step 2: demanded load flow Q = S*ve + Q_comp (+ the optional pressure loop k3). With the
  storage function M*z2^2/2 + C*z3^2/2 the plant's own -S*z2 term cancels step 1's cross term,
  so the measured velocity is not cancelled: the loop is a velocity source.
- Q_comp = C*(M*j_d + b*a_d + Fc*fs'(v_d)*a_d)/S from the reference only (friction
  pre-compression: the chambers are loaded before the velocity reverses, the static peak
  included; eq. (1) of the paper has viscous friction only, the bench has dry friction).
- Feed-forward led by the nominal valve (1 + 2*zeta/wv*s + s^2/wv^2) and aimed ``lead_s`` past
  the sample (the middle of the zero-order hold plus any transport latency).
- Flow inversion, eq. (3)-(4) with the block in series: each orifice sees its side's drop minus
  the block's Rl*|Q| + Rt*Q^2 at the demanded flow (floored at half the side drop); u = Q /
  (eta*alpha*F), F the volume-weighted mean of the two orifice square roots (the weights of
  eq. 9). Supply and tank pressures measured.

Adaptation (each estimate projected onto its box, ``ArcBounds``):

- eta and the block scale s: indirect, by recursive least squares on the flow equation of each
  path, Q^2 = (eta*alpha)^2 * x^2 * (dp_side - s*(Rl*|Q| + Rt*Q^2)), linear in
  ((eta*alpha)^2, (eta*alpha)^2*s), with Q from the filtered velocity and pressure rates
  (Q1 = S*v + V1/beta*dp1/dt, eq. 2) and the spool x from the nominal valve model; all signals
  through one low-pass filter. Which of the two a reference excites is the information matrix
  of this regression (``FlowRegression``).
- Coulomb friction: the filtered-error gradient. eps is H(s) = (k1*s + ki)/(s^2 + k1*s + ki),
  an SPR filter, of the velocity error; the regressor of Fc in the velocity error goes through
  the same H, and Fc_hat -= gamma*eps*H[phi] (normalised by 1 mm/s).
- The lumped disturbance: the integral term ki*int(e) of ve, a flow offset d = -S*ki*int(e)
  [m^3/s] held in its bound (conditional integration past it).

Skipped ticks (docs/controller.md, "Skipped ticks"): the next command makes up the flow the
held one missed (``skip_makeup``), or (``skip_cancel``) the held ticks' deviation is carried on
the design model's linearisation (``deviation_model``), masked from the feedback and cancelled
by an LQ-stepped correction.

Plain floats throughout: this runs at 1 kHz.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

from rac_core.controller import MAX_STEP_TICKS, Controller
from rac_core.model import CylinderModel


def _require(obj: object, positive: tuple[str, ...], nonnegative: tuple[str, ...]) -> None:
    """ValueError naming the first field of ``obj`` that is not > 0 (``positive``) or not
    >= 0 (``nonnegative``)."""
    for names, ok, what in ((positive, lambda v: v > 0.0, "> 0"),
                            (nonnegative, lambda v: v >= 0.0, ">= 0")):
        for name in names:
            if not ok(getattr(obj, name)):
                raise ValueError(f"{name} must be {what}, got {getattr(obj, name)}")


SQRT_FLOOR = 1.0e3  # [Pa] smallest orifice drop the inversion divides by (0.01 bar)
IDENTIFIABLE_SE = 0.02  # eta, block: relative standard error at most this (10 % is 5 sigma)
IDENTIFIABLE_TAU = 0.2  # Fc, lag: the gradient's time constant at most this share of the run


@dataclass(frozen=True, slots=True)
class ArcGains:
    """Design constants of the ARC (docs/controller.md, "The ARC").

    k1 [1/s], ki [1/s^2]: the velocity-error filter H(s) = (k1 s + ki)/(s^2 + k1 s + ki).
    k2 [N*s/m], k3 [1/s]: the optional pressure loop z3 = PL - PLd (0: pure velocity source).
    lead_s [s]: how far past the acting instant the feed-forward aims (half a tick: the ZOH).
    latency_s [s]: the transport latency the gains are tuned for (sample to command acting,
        bench.timing): the feed-forward aims lead_s + latency_s ahead, the spool model of the
        regression applies each command that late.
    valve_lead: lead the feed-forward by the nominal valve's inverse. block_inversion: the
        block in series with the orifices in the flow inversion. precompression: Q_comp.
    orifice_floor: the least share of a side's drop the inversion leaves the orifice (the block
        estimate may be too high; 0 < floor < 1).
    sf_velocity [m/s]: width of the friction sign function sf(v) = tanh(v/sf_velocity).
    stribeck: the prior's static friction peak in the friction model (Fc_hat scales the whole
        curve, the data sheet's Fs/Fc kept); False: Coulomb only.
    gamma_fc [N^2/(m/s)^2/s]: Coulomb adaptation gain (0: fixed at the prior).
    gamma_lag [s^2/m^2]: valve-lag adaptation gain (0: fixed at the prior
        2*zeta/wv).
    rls_time_s [s]: forgetting time constant of the flow regression; rls_filter_hz [Hz] its
        low-pass; rls_min_opening [V]: spool openings below this are not regressed (the
        critically centred valve near null); rls_p0: initial covariance (prior weight);
        rls_every: ticks per update (the regressed signals are low-passed far below 1 kHz).
    rest_band [m]: while the reference rests (v_d = a_d = 0), int(e) holds inside this band:
        integrating static friction's last micrometres gives stick-slip hunting.
    u_max [V]: command saturation. adapt: False fixes every estimate at its prior.
    skip_makeup: after skipped ticks (no command went out, the valve held the last one) the
        next command makes up the volume the held one missed, from the feed-forward's trend;
        and after a late one (``missed_command``), what it missed.
    skip_makeup_scale [-]: the share of that make-up sent after a skip (with kd_skip on the
        control model less rings less: 0.75).
    kd_skip [-], kd_skip_ticks: for that many ticks from a skip, the load-pressure rate
        damps the hydraulic mode the held command and its make-up ring: Q -= C*kd_skip*dPL/dt
        (0: off; without skips the law is unchanged).
    skip_cancel: instead of the make-up, cancel what held ticks did to the plant on the design
        model (``deviation_model``, an ideal valve; the `control` and `bench` sets), the law's
        feedback fed the measurements net of it. skip_weight [-]: the LQ weight of the correction's
        steps against the position deviation (``deviation_model``). skip_hold_ticks: the
        adaptation's hold from a skip with it (``skip_hold_s``).
    """

    k1: float = 100.0
    ki: float = 2.0e4
    k2: float = 0.0
    k3: float = 0.0
    lead_s: float = 0.5e-3
    latency_s: float = 0.0
    valve_lead: bool = True
    block_inversion: bool = True
    precompression: bool = True
    orifice_floor: float = 0.1
    sf_velocity: float = 1.0e-3
    stribeck: bool = True
    gamma_fc: float = 1.0e11
    gamma_lag: float = 1.0
    rls_time_s: float = 2.0
    rls_filter_hz: float = 30.0
    rls_min_opening: float = 0.5
    rls_p0: float = 1.0
    rls_every: int = 4
    rest_band: float = 2.0e-6
    u_max: float = 10.0
    adapt: bool = True
    skip_makeup: bool = True
    skip_makeup_scale: float = 1.0
    kd_skip: float = 0.0
    kd_skip_ticks: int = 10
    skip_cancel: bool = False
    skip_weight: float = 0.3
    skip_hold_ticks: int = 6

    def __post_init__(self) -> None:
        _require(self, ("k1", "ki", "sf_velocity", "rls_time_s", "rls_filter_hz", "u_max",
                        "rls_p0"),
                 ("k2", "k3", "lead_s", "latency_s", "rest_band", "gamma_fc", "gamma_lag",
                  "rls_min_opening", "kd_skip", "skip_makeup_scale"))
        if not self.skip_weight > 0.0:
            raise ValueError(f"skip_weight must be > 0, got {self.skip_weight}")
        if not 0.0 < self.orifice_floor < 1.0:
            raise ValueError(f"orifice_floor must be within (0, 1), got {self.orifice_floor}")
        if self.skip_hold_ticks < 0:
            raise ValueError(f"skip_hold_ticks must be >= 0, got {self.skip_hold_ticks}")
        if not 1 <= self.rls_every <= 50:
            raise ValueError(f"rls_every must be within 1..50, got {self.rls_every}")
        if self.kd_skip_ticks < 0:
            raise ValueError(f"kd_skip_ticks must be >= 0, got {self.kd_skip_ticks}")


@dataclass(frozen=True, slots=True)
class Datasheet:
    """What the data sheet says beyond [nominal] (the config's [datasheet]).

    block_laminar [Pa*s/m^3], block_turbulent [Pa*s^2/m^6]: the block's pipe per side.
    valve_hz, valve_damping: the valve's second order. coulomb [N], static [N],
    stribeck_velocity [m/s]: the dry friction (Fc + (Fs - Fc)*exp(-(v/vs)^2))*sf(v);
    static = coulomb: Coulomb only.
    """

    block_laminar: float = 1.0e9
    block_turbulent: float = 6.0e13
    valve_hz: float = 150.0
    valve_damping: float = 0.7
    coulomb: float = 30.0
    static: float = 45.0
    stribeck_velocity: float = 5.0e-3


@dataclass(frozen=True, slots=True)
class ArcPrior(Datasheet):
    """What the ARC starts from (every suite case gets the same): the data sheet and
    eta, beta, b as [nominal]. Build it with keywords (the data sheet's fields come first)."""

    eta: float = 2.545e-7
    beta: float = 1.7e9
    b: float = 400.0

    def __post_init__(self) -> None:
        _require(self, ("eta", "beta", "valve_hz", "valve_damping", "stribeck_velocity"),
                 ("b", "block_laminar", "block_turbulent", "coulomb"))
        if self.static < self.coulomb:
            raise ValueError(f"static friction must be >= coulomb, got {self.static}"
                             f" < {self.coulomb}")


@dataclass(frozen=True, slots=True)
class ArcBounds:
    """Projection boxes: eta and the block scale as factors of the prior, Coulomb in N, the
    lumped flow disturbance in m^3/s (symmetric)."""

    eta: tuple[float, float] = (0.5, 2.0)
    block: tuple[float, float] = (0.0, 5.0)
    coulomb: tuple[float, float] = (0.0, 150.0)
    disturbance: float = 2.0e-5
    valve_lag: tuple[float, float] = (0.0, 4.0e-3)

    def __post_init__(self) -> None:
        lo, hi = self.eta
        if not 0.0 < lo <= 1.0 <= hi:
            raise ValueError(f"eta bounds need 0 < low <= 1 <= high, got {lo, hi}")
        lo, hi = self.block
        if not 0.0 <= lo <= 1.0 <= hi:
            raise ValueError(f"block bounds need 0 <= low <= 1 <= high, got {lo, hi}")
        lo, hi = self.coulomb
        if not 0.0 <= lo < hi:
            raise ValueError(f"coulomb bounds need 0 <= low < high, got {lo, hi}")
        if not self.disturbance > 0.0:
            raise ValueError("disturbance bound must be > 0")
        lo, hi = self.valve_lag
        if not -1e-3 <= lo < hi:  # below 0: less lead than the ZOH's half tick
            raise ValueError(f"valve_lag bounds need -1 ms <= low < high, got {lo, hi}")

    def boxes(self, eta_prior: float) -> dict[str, tuple[float, float]]:
        """The projection box of each adapted estimate, by TELEMETRY name (eta's around
        the prior's ``eta_prior``)."""
        return {"eta_h": (self.eta[0] * eta_prior, self.eta[1] * eta_prior),
                "block_h": self.block, "fc_h": self.coulomb,
                "d_h": (-self.disturbance, self.disturbance), "lag_h": self.valve_lag}


def zoh_second_order(wn: float, zeta: float, dt: float) -> tuple[float, ...]:
    """Zero-order-hold discretisation of x'' = wn^2*(u - x) - 2*zeta*wn*x' with u held over dt.

    Returns (f11, f12, f21, f22, g1, g2): [x, x'](t + dt) = F @ [x, x'](t) + G*u. Built once
    (at construction) by 256 RK4 steps of each basis response (within 1e-12 of the exact
    matrix exponential at 150 Hz and 1 ms): plain floats, no numpy.
    """
    n = 256
    h = dt / n

    def rhs(x: float, xd: float, u: float) -> tuple[float, float]:
        return xd, wn * wn * (u - x) - 2.0 * zeta * wn * xd

    def run(x: float, xd: float, u: float) -> tuple[float, float]:
        for _ in range(n):
            k1 = rhs(x, xd, u)
            k2 = rhs(x + 0.5 * h * k1[0], xd + 0.5 * h * k1[1], u)
            k3 = rhs(x + 0.5 * h * k2[0], xd + 0.5 * h * k2[1], u)
            k4 = rhs(x + h * k3[0], xd + h * k3[1], u)
            x += h / 6.0 * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
            xd += h / 6.0 * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
        return x, xd

    f11, f21 = run(1.0, 0.0, 0.0)
    f12, f22 = run(0.0, 1.0, 0.0)
    g1, g2 = run(0.0, 0.0, 1.0)
    return f11, f12, f21, f22, g1, g2


def _mat(a: list[list[float]], b: list[list[float]]) -> list[list[float]]:
    """The matrix product a @ b of lists (construction only)."""
    return [[sum(x * b[k][j] for k, x in enumerate(row)) for j in range(len(b[0]))]
            for row in a]


def _vec(a: list[list[float]], x: list[float]) -> list[float]:
    """a @ x of lists (construction only)."""
    return [sum(r * xi for r, xi in zip(row, x, strict=True)) for row in a]


#: ``deviation_model``'s (Phi, Gamma, K).
DeviationModel = tuple[list[list[float]], list[float], list[float]]


def deviation_model(mass: float, area: float, b: float, c_load: float, dt: float,
                    weight: float) -> DeviationModel:
    """ZOH of the design model's deviation (eqs. 1-2 linearised, ideal valve) in (y, v, PL)
    with a load-flow input held over dt: Phi, Gamma; and the row K of the correction's step,
    dc = K @ (dx_next, c_last), the discrete LQ regulator of z = (dx, c) that minimises
    sum((dy/1 um)^2 + weight*(dc*dt/S/1 um)^2): the position error the skip leaves against the
    correction's steps, which a held tick misses (it repeats c)."""
    a = [[0.0, 1.0, 0.0], [0.0, -b / mass, area / mass], [0.0, -area / c_load, 0.0]]
    bb = [0.0, 0.0, 1.0 / c_load]
    # exp(A dt) and int_0^dt exp(A s) ds B by their series (|A dt| ~ 1: 30 terms, ~1e-15)
    phi = [[float(i == j) for j in range(3)] for i in range(3)]
    term = [row[:] for row in phi]
    integ = [[dt * float(i == j) for j in range(3)] for i in range(3)]
    for k in range(1, 30):
        term = [[x * dt / k for x in row] for row in _mat(term, a)]
        phi = [[phi[i][j] + term[i][j] for j in range(3)] for i in range(3)]
        integ = [[integ[i][j] + term[i][j] * dt / (k + 1) for j in range(3)] for i in range(3)]
    gam = _vec(integ, bb)
    # z' = Az z + Bz dc, Az = [[Phi, G], [0, 1]], Bz = [G; 1]; scaled to 1 um and to the flow
    # that moves the piston 1 um in a tick, so the Riccati iteration is well conditioned
    ys, qs = 1.0e-6, 1.0e-6 * area / dt
    sc = [ys, ys / dt, ys * area / (dt * dt * c_load), qs]  # y, v, PL, c per unit
    az = [[*phi[i], gam[i]] for i in range(3)] + [[0.0, 0.0, 0.0, 1.0]]
    az = [[az[i][j] * sc[j] / sc[i] for j in range(4)] for i in range(4)]
    bz = [gam[0] * qs / sc[0], gam[1] * qs / sc[1], gam[2] * qs / sc[2], 1.0]
    p = [[float(i == j == 0) for j in range(4)] for i in range(4)]
    kz = [0.0] * 4
    for _ in range(2000):  # P = Q + Az' P (Az - Bz K), K = (R + Bz' P Bz)^-1 Bz' P Az
        pb = _vec(p, bz)
        den = weight + sum(x * y for x, y in zip(bz, pb, strict=True))
        pa = _mat(p, az)
        k_new = [sum(bz[i] * pa[i][j] for i in range(4)) / den for j in range(4)]
        acl = [[az[i][j] - bz[i] * k_new[j] for j in range(4)] for i in range(4)]
        p = _mat([list(col) for col in zip(*az, strict=True)], _mat(p, acl))
        p[0][0] += 1.0
        done = max(abs(x - y) for x, y in zip(k_new, kz, strict=True)) < 1e-13
        kz = k_new
        if done:
            break
    return phi, gam, [-kz[j] * qs / sc[j] for j in range(4)]


_DEVIATION_MODELS: dict[tuple[float, ...], DeviationModel] = {}


def _deviation_model_cached(mass: float, area: float, b: float, c_load: float, dt: float,
                            weight: float) -> DeviationModel:
    """``deviation_model``, each set of arguments solved once per process (nine Riccati
    iterations in plain floats take ~45 ms: a sweep builds a controller per run). Read only."""
    key = (mass, area, b, c_load, dt, weight)
    found = _DEVIATION_MODELS.get(key)
    if found is None:
        found = _DEVIATION_MODELS[key] = deviation_model(mass, area, b, c_load, dt, weight)
    return found


class FlowRegression:
    """The flow equation of one valve path as a linear regression (indirect adaptation).

    Q^2 = a1*x^2*dp - a2*x^2*(Rl*|Q| + Rt*Q^2) with a1 = (eta*alpha)^2, a2 = a1*s (eqs. 3-4
    with the block in series), normalised so that the prior is theta = (1, 1):
    target Q^2/Qn^2, regressors a1n*x^2*dp/Qn^2 and -a1n*x^2*(Rl*|Q| + Rt*Q^2)/Qn^2.
    ``sample`` gives (phi1, phi2, target) for one path.
    """

    __slots__ = ("a1n", "inv_qn2", "rl", "rt")

    def __init__(self, prior: ArcPrior, alpha: float, q_norm: float = 1.0e-4) -> None:
        self.a1n = (prior.eta * alpha) ** 2
        self.inv_qn2 = 1.0 / (q_norm * q_norm)
        self.rl, self.rt = prior.block_laminar, prior.block_turbulent

    def sample(self, x: float, dp: float, q: float) -> tuple[float, float, float]:
        """Regressors and target for spool x [V], side drop dp [Pa], path flow q [m^3/s]."""
        aq = q if q > 0.0 else -q
        x2 = self.a1n * x * x * self.inv_qn2
        return x2 * dp, -x2 * (self.rl * aq + self.rt * aq * aq), q * q * self.inv_qn2


class ArcController(Controller):
    """The ARC (module docstring), one call per sample; implements ``rac_core.controller``'s
    ``Controller``.

    Discrete-time choices: int(e), the filters and the estimates step over the given dt (one
    tick, or n + 1 after n skipped ones); ``hold_adaptation`` pauses every estimate (a sample
    already used, a late tick): adapting on a command that never acted drives them away.
    """

    PREDICTED: ClassVar[bool] = False  # rac_core.controller.Controller.PREDICTED

    def __init__(self, model: CylinderModel, gains: ArcGains, prior: ArcPrior,
                 bounds: ArcBounds, dt: float = 1.0e-3) -> None:
        self.model, self.gains, self.prior, self.box = model, gains, prior, bounds
        self.dt = dt
        s = model.area
        self._s = s
        self._c = model.c
        self._v0 = model.v0
        self._m = model.mass
        self._alpha = model.alpha
        wv = 2.0 * math.pi * prior.valve_hz
        self._lag0 = 2.0 * prior.valve_damping / wv if gains.valve_lead else 0.0  # 1/G_v(s)
        self._tau2 = 1.0 / (wv * wv) if gains.valve_lead else 0.0
        # the spool model for the RLS: a command acts latency_s = n*dt + r after its sample,
        # so a tick holds the command n + 1 back for r, then the one n back (split ZOH)
        n_lat, r = divmod(gains.latency_s, dt)
        if dt - r < 1e-12 * dt:  # a whole number of ticks, up to rounding
            n_lat, r = n_lat + 1, 0.0
        self._n_lat = int(n_lat)
        self._valve_r = zoh_second_order(wv, prior.valve_damping, r) if r > 0.0 else None
        self._valve = zoh_second_order(wv, prior.valve_damping, dt - r)
        wf = 2.0 * math.pi * gains.rls_filter_hz
        self._filt = zoh_second_order(wf, 0.8, dt)  # one low-pass for every regressed signal
        self._reg = FlowRegression(prior, model.alpha)
        self._floor = gains.orifice_floor
        self._every = gains.rls_every
        self._lam = math.exp(-dt * gains.rls_every / gains.rls_time_s)  # forgetting per update
        self._rl = prior.block_laminar if gains.block_inversion else 0.0
        self._rt = prior.block_turbulent if gains.block_inversion else 0.0
        self._i_max = bounds.disturbance / (s * gains.ki)  # |int(e)| bound from |d| <= box
        # the static peak as a share of Coulomb, r = (Fs - Fc)/Fc: friction = Fc*(1 + r*g)*sf
        # with g = exp(-(v/vs)^2), so the one adapted Fc_hat scales the data sheet's curve
        st = gains.stribeck and prior.coulomb > 0.0
        self._r_st = (prior.static - prior.coulomb) / prior.coulomb if st else 0.0
        self._inv_vst = 1.0 / prior.stribeck_velocity
        # skip_cancel's deviation model per 1/8 of the stroke: C, so the mode, moves with y
        self._dev_step = model.stroke / 8.0
        self._devs = [] if not gains.skip_cancel else [
            _deviation_model_cached(model.mass, s, prior.b, (self._v0 ** 2 - (s * yj) ** 2)
                                    / (2.0 * self._v0 * prior.beta), dt, gains.skip_weight)
            for yj in (self._dev_step * (j - 4) for j in range(9))]
        self.reset()

    def reset(self, y0: float = 0.0) -> None:
        """Clear the integral and the filters; estimates back to the prior."""
        pr = self.prior
        self.int_e = 0.0
        self.eps = 0.0
        self.eta_h = pr.eta
        self.block_h = 1.0
        self.fc_h = pr.coulomb
        self.lag_h = self._lag0  # the valve's group delay 2*zeta/wv [s], led on the ff
        self._sat = 0
        self.hold_adaptation = False
        self.missed_command = 0.0  # rac_core.controller.Controller.missed_command
        self._xv = self._xvd = 0.0  # nominal spool model [V, V/s]
        self._u_past = [0.0] * (self._n_lat + 1)  # the commands sent, newest last
        self._q_ff = 0.0  # the last feed-forward flow, for a skip's make-up [m^3/s]
        self._pl = math.nan  # the last load pressure p1 - p2, for kd_skip's rate [Pa]
        self._damp_left = 0  # ticks of kd_skip left
        # skip_cancel: the deviation (y, v, PL) the held ticks and the corrections leave at the
        # next sample, the correction in the last command sent [m^3/s], the model in use
        self._dx = (0.0, 0.0, 0.0)
        self._dq = 0.0
        self._dev: DeviationModel | None = None
        # low-passed (value, rate) of y, p1, p2 and the spool model; None until the first sample
        self._fy = self._fyd = self._f1 = self._f1d = self._f2 = self._f2d = 0.0
        self._fx = self._fxd = self._fs = self._fsd = self._ft = self._ftd = 0.0
        self._fresh = True
        self._tick = 0
        self._th1 = self._th2 = 1.0  # RLS: a1/a1n, a2/a1n
        # what the run excited (``report``): the flow regression's information sum(phi phi^T)
        # and residuals, without forgetting; the gradients' sum of H[phi]^2 and ticks adapted
        self._r11 = self._r12 = self._r22 = self._ssr = 0.0
        self._n_reg = 0
        self._hfc2 = self._hlag2 = 0.0
        self._n_adapt = 0
        p0 = self.gains.rls_p0
        self._p11, self._p12, self._p22 = p0, 0.0, p0
        self._hfc = [0.0, 0.0]  # H[phi] states (value, rate) of the Fc and lag regressors
        self._hlag = [0.0, 0.0]

    def update(
        self,
        ref: tuple[float, float, float, float],
        x: tuple[float, float, float],
        p: tuple[float, float, float, float],
        dt: float,
    ) -> float:
        """One control step: the saturated valve command u [V]."""
        g = self.gains
        yd, vd, ad, jd = ref
        y, v, _a = x
        p1, p2, ps, pt = p
        s, m = self._s, self._m
        # feed-forward flow from the reference, led by the valve and aimed lead_s ahead
        h = g.lead_s + g.latency_s
        t1, t2 = self.lag_h, self._tau2
        w_ff = vd + (h + t1) * ad + (0.5 * h * h + t1 * h + t2) * jd
        vol1 = self._v0 + s * yd
        vol2 = self._v0 - s * yd
        c_h = vol1 * vol2 / ((vol1 + vol2) * self.prior.beta)  # C of eq. (2), at the reference
        q_comp = 0.0
        phi_fc = 0.0
        if g.precompression:
            vs = g.sf_velocity
            va = vd + (h + t1) * ad  # the reversal, aimed like the rest
            th = math.tanh(va / vs)
            dsf = (1.0 - th * th) / vs * ad  # d/dt sf(v_d)
            r = self._r_st
            if r > 0.0:  # d/dt of (1 + r*g)*sf: the static peak the chambers must swing too
                w = va * self._inv_vst
                gs = math.exp(-w * w)
                dsf = (1.0 + r * gs) * dsf - 2.0 * r * w * self._inv_vst * gs * th * ad
            phi_fc = c_h * dsf / s  # [m^3/s per N]
            q_comp = c_h * (m * jd + self.prior.b * ad) / s + self.fc_h * phi_fc
        n = 1 if dt < 1.5 * self.dt else min(round(dt / self.dt), MAX_STEP_TICKS)
        y_raw, p1_raw, p2_raw = y, p1, p2
        dev = self._dev
        dx_next: tuple[float, float, float] | None = None
        if g.skip_cancel and (n > 1 or dev is not None):
            # the plant's deviation from where the commands the law meant would have taken it:
            # the tick after the last command held it (correction _dq), then n - 1 ticks held
            # it where the law, on the feed-forward's trend r, meant r, 2r ... more
            if dev is None:
                j = min(max(round(y / self._dev_step) + 4, 0), 8)
                dev = self._dev = self._devs[j]
            phi, gam, _k = dev
            r_ff = (s * w_ff + q_comp - self._q_ff) / n
            dx, c = self._dx, self._dq
            nxt = dx
            for i in range(n):
                if i:  # the sample's instant reached: it shows dx
                    dx = nxt
                d = c - i * r_ff
                nxt = (phi[0][0] * dx[0] + phi[0][1] * dx[1] + phi[0][2] * dx[2] + gam[0] * d,
                       phi[1][0] * dx[0] + phi[1][1] * dx[1] + phi[1][2] * dx[2] + gam[1] * d,
                       phi[2][0] * dx[0] + phi[2][1] * dx[1] + phi[2][2] * dx[2] + gam[2] * d)
            dx_next = nxt
            # the feedback answers the plant net of the deviation the correction cancels:
            # answering it too is the make-up's second pulse that rings the mode
            y -= dx[0]
            v -= dx[1]
            w1 = (self._v0 - s * y) / (2.0 * self._v0)  # dp1 = dPL*V2/(V1 + V2), eq. (2)
            p1 -= dx[2] * w1
            p2 += dx[2] * (1.0 - w1)
        e = y - yd
        # conditional integration (anti-windup), the lumped-disturbance box, and no
        # integrating inside rest_band while the reference rests (stick-slip hunting)
        i_new = self.int_e + e * dt
        resting = (-1e-6 < vd < 1e-6 and -1e-4 < ad < 1e-4  # 1 um/s, 0.1 mm/s^2
                   and -g.rest_band < e < g.rest_band)
        if not ((self._sat < 0 and e > 0.0) or (self._sat > 0 and e < 0.0) or resting):
            lim = self._i_max
            self.int_e = lim if i_new > lim else (-lim if i_new < -lim else i_new)
        eps = g.k1 * e + g.ki * self.int_e
        q = s * (w_ff - eps) + q_comp
        if g.k3 > 0.0:  # pressure loop: z3 = PL - PLd, PLd from step 1 (velocity source + damping)
            ev = v - vd
            ve = vd - eps
            dve = ad - g.k1 * ev - g.ki * e
            sfd = math.tanh(vd / g.sf_velocity)
            if self._r_st > 0.0:
                w = vd * self._inv_vst
                sfd *= 1.0 + self._r_st * math.exp(-w * w)
            pld = (m * dve + self.prior.b * v + self.fc_h * sfd - g.k2 * (v - ve)) / s
            q -= c_h * g.k3 * ((p1 - p2) - pld)
        q_ff = s * w_ff + q_comp  # the feed-forward flow: the reference's alone
        q_ff_last, self._q_ff = self._q_ff, q_ff
        if dx_next is not None and dev is not None:
            # the correction's step from the deviation model's row (``deviation_model``)
            k, c = dev[2], self._dq
            c += k[0] * dx_next[0] + k[1] * dx_next[1] + k[2] * dx_next[2] + k[3] * c
            self._dx, self._dq = dx_next, c
            q += c
            if (-1e-12 < c < 1e-12 and -1e-12 < dx_next[0] < 1e-12  # done: 1e-12 m^3/s, 1 pm,
                    and -1e-3 < dx_next[2] < 1e-3):  # 1 mPa
                self._dx, self._dq, self._dev = (0.0, 0.0, 0.0), 0.0, None
        elif n > 1 and g.skip_makeup:
            # n - 1 skipped ticks held the last command where the feed-forward, on its trend
            # r = (q_ff - q_ff_last)/n, wanted r, 2r ... more: their sum, r*n*(n-1)/2, goes
            # out now. The feed-forward's trend, not the command's: after a skip the command
            # also answers the error the held ticks left, which the sample already shows
            # (made up (n-1)/2 times over, 10 skipped ticks kicked the valve: 131 um, 82 now)
            q += g.skip_makeup_scale * (q_ff - q_ff_last) * (n - 1) / 2
        if g.kd_skip > 0.0:
            # the held command and its make-up are a flow pulse pair that rings the hydraulic
            # mode (1000 rad/s on the control model), which at one tick of latency only the
            # pressure loop damps, barely: its feedback lags ~86 deg there. The rate of PL,
            # lagging ~115 deg, damps it (zeta ~ kd_skip*sin(115 deg)/2); applied always it
            # costs tracking (control model, kd 0.2: 0.375 um against 0.321 without skips)
            pl = p1 - p2
            if n > 1:
                self._damp_left = g.kd_skip_ticks
            if self._damp_left > 0:
                self._damp_left -= 1
                if self._pl == self._pl:
                    q -= c_h * g.kd_skip * (pl - self._pl) / dt
            self._pl = pl
        u = self._invert(q, y_raw, p1_raw, p2_raw, ps, pt)
        if g.skip_makeup:
            # the last command came late and never acted: the one before held instead, for
            # a tick; what the valve missed goes out now, as after a skip
            u += self.missed_command
        self.missed_command = 0.0
        umax = g.u_max
        if u > umax:
            u, self._sat = umax, 1
        elif u < -umax:
            u, self._sat = -umax, -1
        else:
            self._sat = 0
        if self._sat and self._dev is not None:
            # a saturated command did not deliver the correction: the model no longer knows
            # the plant's deviation, and the feedback takes the measurements as they are
            self._dx, self._dq, self._dev = (0.0, 0.0, 0.0), 0.0, None
        for _ in range(n):
            self._filter(y_raw, p1_raw, p2_raw, ps, pt)
        self._tick += 1
        if g.adapt and not self.hold_adaptation:
            self._n_adapt += 1
            if self._tick % self._every == 0:
                self._adapt_flow()
            # gradients eps*H[phi] (``_spr``): Fc's velocity error per N is phi_fc/S, the lag's a_d
            if g.gamma_fc > 0.0:
                hphi = self._spr(self._hfc, phi_fc / s, dt)
                self._hfc2 += hphi * hphi
                fc = self.fc_h - g.gamma_fc * dt * eps * hphi
                lo, hi = self.box.coulomb
                self.fc_h = lo if fc < lo else (hi if fc > hi else fc)
            if g.gamma_lag > 0.0:
                hphi = self._spr(self._hlag, ad, dt)
                self._hlag2 += hphi * hphi
                lag = self.lag_h - g.gamma_lag * dt * eps * hphi
                lo, hi = self.box.valve_lag
                self.lag_h = lo if lag < lo else (hi if lag > hi else lag)
        self._spool(u, n)
        self.eps = eps
        return u

    @property
    def skip_hold_s(self) -> float | None:
        """With skip_cancel: skip_hold_ticks (``Controller.skip_hold_s``). The held tick's
        deviation is masked from eps and mostly cancelled by then, and the regression's spool
        model holds the command as the valve did: little of the skip is left to adapt on (the
        bench's 20 ms starved the adaptation at 5 % skipped ticks)."""
        return self.gains.skip_hold_ticks * self.dt if self.gains.skip_cancel else None

    def _spr(self, st: list[float], phi: float, dt: float) -> float:
        """H[phi], H(s) = (k1 s + ki)/(s^2 + k1 s + ki) the filter eps sees: one semi-implicit
        Euler step of its state ``st`` = [value, rate] (updated in place)."""
        k1, ki = self.gains.k1, self.gains.ki
        hp, hpd = st
        hpd += dt * (ki * (phi - hp) - k1 * hpd)
        hp += dt * hpd
        st[0], st[1] = hp, hpd
        return hp + k1 / ki * hpd

    def _spool(self, u: float, n: int) -> None:
        """Move the spool model on by n ticks, u sent now (acting latency_s after the sample);
        over the n - 1 skipped ticks before it the valve held the last command sent."""
        past = self._u_past
        f11, f12, f21, f22, g1, g2 = self._valve
        xv, xvd = self._xv, self._xvd
        vr = self._valve_r
        for i in range(n):
            past.append(u if i == n - 1 else past[-1])
            u_old = past.pop(0)  # the command n_lat + 1 back: it acts until r into the tick
            if vr is not None:
                r11, r12, r21, r22, h1, h2 = vr
                xv, xvd = r11 * xv + r12 * xvd + h1 * u_old, r21 * xv + r22 * xvd + h2 * u_old
            ua = past[0]  # the one n_lat back acts for the rest of the tick
            xv, xvd = f11 * xv + f12 * xvd + g1 * ua, f21 * xv + f22 * xvd + g2 * ua
        self._xv, self._xvd = xv, xvd

    def _invert(self, q: float, y: float, p1: float, p2: float, ps: float, pt: float) -> float:
        """u for the load flow q: eqs. (3)-(4) with the block in series (module docstring)."""
        if q >= 0.0:
            d1, d2 = ps - p1, p2 - pt
        else:
            d1, d2 = p1 - pt, ps - p2
        aq = q if q >= 0.0 else -q
        blk = self.block_h * (self._rl + self._rt * aq) * aq
        fl = self._floor
        d1 = max(d1 - blk, fl * d1, SQRT_FLOOR)
        d2 = max(d2 - blk, fl * d2, SQRT_FLOOR)
        c = self._c
        f = ((c - y) * math.sqrt(d1) + (c + y) * math.sqrt(d2)) / (2.0 * c)  # eq. (9) weights
        return q / (self.eta_h * self._alpha * f)

    def _filter(self, y: float, p1: float, p2: float, ps: float, pt: float) -> None:
        """Advance the regression's low-pass on the measurements and the spool model (one
        tick). Every regressed signal goes through it: the supply sags at twice the sine's
        frequency, and unfiltered it would meet the others 2*zeta/wf (13 ms) early."""
        if self._fresh:  # first sample: start settled
            self._fy, self._f1, self._f2, self._fx = y, p1, p2, self._xv
            self._fs, self._ft = ps, pt
            self._fresh = False
            return
        f11, f12, f21, f22, g1, g2 = self._filt
        a, b = self._fy, self._fyd
        self._fy, self._fyd = f11 * a + f12 * b + g1 * y, f21 * a + f22 * b + g2 * y
        a, b = self._f1, self._f1d
        self._f1, self._f1d = f11 * a + f12 * b + g1 * p1, f21 * a + f22 * b + g2 * p1
        a, b = self._f2, self._f2d
        self._f2, self._f2d = f11 * a + f12 * b + g1 * p2, f21 * a + f22 * b + g2 * p2
        a, b, xv = self._fx, self._fxd, self._xv
        self._fx, self._fxd = f11 * a + f12 * b + g1 * xv, f21 * a + f22 * b + g2 * xv
        a, b = self._fs, self._fsd
        self._fs, self._fsd = f11 * a + f12 * b + g1 * ps, f21 * a + f22 * b + g2 * ps
        a, b = self._ft, self._ftd
        self._ft, self._ftd = f11 * a + f12 * b + g1 * pt, f21 * a + f22 * b + g2 * pt

    def _adapt_flow(self) -> None:
        """RLS on both valve paths, then eta_h, block_h projected into their boxes."""
        yf, vf, p1, dp1, p2, dp2 = self._fy, self._fyd, self._f1, self._f1d, self._f2, self._f2d
        ps, pt = self._fs, self._ft
        xs = self._fx
        g = self.gains
        if (xs if xs > 0.0 else -xs) < g.rls_min_opening:
            return
        s = self._s
        vol1 = self._v0 + s * yf
        vol2 = self._v0 - s * yf
        beta = self.prior.beta
        q1 = s * vf + vol1 / beta * dp1  # flow into chamber 1, eq. (2)
        q2 = s * vf - vol2 / beta * dp2  # flow out of chamber 2
        sides = ((ps - p1, q1), (p2 - pt, q2)) if xs > 0.0 else ((p1 - pt, -q1), (ps - p2, -q2))
        lam = self._lam
        th1, th2 = self._th1, self._th2
        p11, p12, p22 = self._p11, self._p12, self._p22
        reg = self._reg
        for dp, qj in sides:
            if qj <= 0.0 or dp <= 0.0:  # flow against the opening: not this model
                continue
            f1, f2, target = reg.sample(xs, dp, qj)
            k1 = p11 * f1 + p12 * f2
            k2 = p12 * f1 + p22 * f2
            den = lam + f1 * k1 + f2 * k2
            k1 /= den
            k2 /= den
            err = target - (th1 * f1 + th2 * f2)
            self._r11 += f1 * f1
            self._r12 += f1 * f2
            self._r22 += f2 * f2
            self._ssr += err * err
            self._n_reg += 1
            th1 += k1 * err
            th2 += k2 * err
            p11, p12, p22 = ((p11 - k1 * (p11 * f1 + p12 * f2)) / lam,
                             (p12 - k1 * (p12 * f1 + p22 * f2)) / lam,
                             (p22 - k2 * (p12 * f1 + p22 * f2)) / lam)
        cap = 1.0e3 * g.rls_p0  # covariance wind-up guard under poor excitation
        if p11 > cap or p22 > cap:
            p11, p12, p22 = min(p11, cap), 0.0, min(p22, cap)
        box = self.box
        lo, hi = box.eta[0] ** 2, box.eta[1] ** 2
        th1 = lo if th1 < lo else (hi if th1 > hi else th1)
        blo, bhi = box.block
        sc = th2 / th1
        sc = blo if sc < blo else (bhi if sc > bhi else sc)
        th2 = sc * th1
        self._th1, self._th2 = th1, th2
        self._p11, self._p12, self._p22 = p11, p12, p22
        self.eta_h = self.prior.eta * math.sqrt(th1)
        self.block_h = sc

    def report(self) -> dict[str, float]:
        """What the run made identifiable (1.0 yes, 0.0 no), with the figures behind it.

        eta and the block scale: the flow regression's standard errors, cov = s^2*R^-1 with
        R = sum(phi phi^T) and s^2 the residual variance, counted at the rate of independent
        samples of its low-pass (2*rls_filter_hz, not the update rate: the residuals are
        correlated); identifiable at a relative standard error <= IDENTIFIABLE_SE.
        Coulomb friction and the valve lag (gradients): the time constant 1/(gamma*mean(H[phi]^2))
        of the error's decay; identifiable when it is under IDENTIFIABLE_TAU of the run.
        """
        g = self.gains
        out: dict[str, float] = {}
        n = self._n_reg
        th1, th2 = self._th1, self._th2
        det = self._r11 * self._r22 - self._r12 * self._r12
        if n > 2 and det > 0.0:
            thin = min(1.0, 2.0 * g.rls_filter_hz * g.rls_every * self.dt)
            s2 = self._ssr / (n - 2) / thin
            v11, v22, v12 = s2 * self._r22 / det, s2 * self._r11 / det, -s2 * self._r12 / det
            out["eta_rel_se"] = 0.5 * math.sqrt(v11) / th1  # eta ~ sqrt(theta1)
            sc = th2 / th1  # block = theta2/theta1, delta method
            var_sc = (v22 - 2.0 * sc * v12 + sc * sc * v11) / (th1 * th1)
            out["block_se"] = math.sqrt(max(var_sc, 0.0))
            out["eta_block_corr"] = v12 / math.sqrt(v11 * v22)
        else:
            out["eta_rel_se"] = out["block_se"] = math.inf
            out["eta_block_corr"] = math.nan
        out["identifiable_eta"] = float(out["eta_rel_se"] <= IDENTIFIABLE_SE)
        # the block as a scale: its standard error against the data-sheet block (1.0)
        out["identifiable_block"] = float(out["block_se"] <= IDENTIFIABLE_SE)
        t_run = self._n_adapt * self.dt
        for name, gamma, h2 in (("fc", g.gamma_fc, self._hfc2), ("lag", g.gamma_lag,
                                                                  self._hlag2)):
            mean = h2 / self._n_adapt if self._n_adapt else 0.0
            tau = 1.0 / (gamma * mean) if gamma * mean > 0.0 else math.inf
            out[f"{name}_time_constant_s"] = tau
            out[f"identifiable_{name}"] = float(tau <= IDENTIFIABLE_TAU * t_run)
        return out

    @property
    def disturbance(self) -> float:
        """The lumped flow disturbance the integral carries, d = -S*ki*int(e) [m^3/s]."""
        return -self._s * self.gains.ki * self.int_e

    def telemetry(self) -> tuple[float, ...]:
        """TELEMETRY order: eps as sigma; no thetas; eta_h, beta_h, b_h; block, Fc, d, lag."""
        nan = math.nan
        return (self.eps, nan, nan, nan, self.eta_h, self.prior.beta, self.prior.b,
                self.block_h, self.fc_h, self.disturbance, self.lag_h)

    def bounds(self) -> dict[str, tuple[float, float]]:
        """The projection box of each adapted estimate, by TELEMETRY name."""
        return self.box.boxes(self.prior.eta)
