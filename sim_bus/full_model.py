"""The full nonlinear plant (the paper's AMESim-style simulation model, sec. 2 and Fig. 2).

Compared with the control model (eqs. (1)-(4)) it adds, each for the reason given:

- valve: 2nd-order spool x (volts-equivalent) driven by u, output saturated at +-u_max; the
  paper's simulation model uses a 2nd-order valve (sec. 2), the control model x = Ksv*u.
- each valve orifice, Q = eta*alpha*x*sqrt(dp) (the form of eqs. (3)-(4)), IN SERIES with one
  block pipe, dp_pipe = Rl*Q + Rt*Q*|Q| (the paper's intermediate block, sec. 2). With
  g = eta*alpha*|x| the path drop is dp = (1/g^2 + Rt)*Q*|Q| + Rl*Q, solved in closed form
  (``series_orifice_flow``), regular at Q = 0 and at g = 0.
- supply pressure ps and return pressure pt are states (pump, relief, accumulator, lines) instead
  of the constants of eq. (4): the supply sags under demand.
- friction: viscous + Coulomb + Stribeck, tanh-smoothed at v = 0 (the paper's "viscous,
  stiction and coulomb" of the simulation model); cross-piston leakage; end stops.
- chamber pressure floor at cavitation (see ``sim_bus.plant``: mass-conserving void volume).

Valve: critically centred and symmetric: for x > 0 the paths P->A (chamber 1) and B->T are open,
for x < 0 A->T and P->B, at x = 0 all are closed (no null leakage).

Initial equilibrium (``reset``): spool 0, v = 0, ps at the pump's regulated pressure with no
demand (the setting, or where the relief takes the pump flow if set below it), pt at the
reservoir pressure, p1 = p2 = (ps + pt)/2 (+-M*g/(2S) with gravity). With the valve closed any
p1 = p2 is an equilibrium; the midpoint is the limit of a symmetric valve with vanishing null
leakage, and the state a real bench reaches after start-up with the valve centred.
"""

from __future__ import annotations

import math
from math import exp, sqrt, tanh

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


def series_orifice_flow(g: float, dp: float, rl: float, rt: float) -> float:
    """Flow [m^3/s] through an orifice of conductance g (Q = g*sqrt(dp)) in series with a pipe.

    Solves dp = (1/g^2 + rt)*Q*|Q| + rl*Q for Q (sign of dp). The root of the quadratic in the
    rationalised form q = 2|dp| / (rl + sqrt(rl^2 + 4*A*|dp|)), A = 1/g^2 + rt, multiplied
    through by g so that g -> 0 gives 0 without dividing by g:
    Q = 2*g*dp / (rl*g + sqrt((rl*g)^2 + 4*|dp|*(1 + rt*g^2))). Needs rl > 0 (or g*dp != 0).
    This is the reference form: the derivative inlines the same expression for speed.
    """
    if g <= 0.0:
        return 0.0
    rlg = rl * g
    return 2.0 * g * dp / (rlg + math.sqrt(rlg * rlg + 4.0 * abs(dp) * (1.0 + rt * g * g)))


class FullModelDerivative(Derivative):
    """The right-hand side of the full model, every constant hoisted into ``_k`` at
    construction: ``rates(y, v, z1, z2, zs, zt, x, mode)`` -> (a, dz1, dz2, dzs, dzt, lam)
    (``sim_bus.integrator.Derivative``)."""

    def __init__(self, p: PlantParams) -> None:
        super().__init__()
        (inv_m, area, v0, beta, v_min, pcav, half, ks, cs, lam_stop, b, fc, vt, inv_vt,
         g_load) = cylinder_constants(p)
        ga = p.eta * p.alpha
        rl = p.block.scale * p.block.laminar
        rt = p.block.scale * p.block.turbulent
        leak = p.leakage
        dfs = p.friction.static - p.friction.coulomb
        inv_vs = 1.0 / p.friction.stribeck_velocity
        sl = p.supply_line
        ps_nominal = p.ps_nominal
        qmax = sl.pump_flow_max
        kpump = qmax / sl.compensator_droop
        prel = sl.relief_pressure
        krel = qmax / sl.relief_override
        p0 = sl.accumulator_precharge
        inv_n = 1.0 / sl.accumulator_exponent
        vacc_n = sl.accumulator_volume / sl.accumulator_exponent
        c_line = sl.line_volume / beta
        pt_nominal = p.pt_nominal
        inv_rret = 1.0 / p.tank_line.resistance
        c_tank = p.tank_line.compliance
        inv_ct = 1.0 / c_tank
        self._k = (
            inv_m, area, v0, beta, v_min, ga, rl, rt, leak, pcav, half, ks, cs, lam_stop, b, fc,
            dfs, inv_vs, vt, inv_vt, g_load, ps_nominal, qmax, kpump, prel, krel, p0, inv_n,
            vacc_n, c_line, pt_nominal, inv_rret, c_tank, inv_ct, -ga, -half, 4.0 * rt,
        )

    def rates(self, y: float, v: float, z1: float, z2: float, zs: float, zt: float, x: float,
              mode: int) -> Rates:
        (
            inv_m, area, v0, beta, v_min, ga, rl, _rt, leak, pcav, half, ks, cs, lam_stop, b, fc,
            dfs, inv_vs, vt, inv_vt, g_load, ps_nominal, qmax, kpump, prel, krel, p0, inv_n,
            vacc_n, c_line, pt_nominal, inv_rret, c_tank, inv_ct, nga, nhalf, rt4,
        ) = self._k  # -ga, -half and 4*rt formed once, not per evaluation (the same floats)
        # physical pressures: the cavitation floor (plant module docstring)
        p1 = z1 if z1 > pcav else pcav
        p2 = z2 if z2 > pcav else pcav
        ps = zs if zs > pcav else pcav
        pt = zt if zt > pcav else pcav
        # valve orifices (eqs. (3)-(4) form) in series with the block pipes: series_orifice_flow
        g = ga * x if x > 0.0 else nga * x
        if g > 0.0:  # then rl*g > 0, so the denominators below are > 0
            rlg = rl * g
            rlg2 = rlg * rlg
            c4 = 4.0 + rt4 * g * g  # 4.0 * rt * g * g, left to right
            g2 = 2.0 * g
            if x > 0.0:
                d = ps - p1  # P -> chamber 1
                r1 = sqrt(rlg2 + c4 * (d if d >= 0.0 else -d))
                q1 = g2 * d / (rlg + r1)
                d = p2 - pt  # chamber 2 -> T
                r2 = sqrt(rlg2 + c4 * (d if d >= 0.0 else -d))
                qt = g2 * d / (rlg + r2)
                q2 = -qt
                qs = q1
                rs = r1
            else:
                d = p1 - pt  # chamber 1 -> T
                r1 = sqrt(rlg2 + c4 * (d if d >= 0.0 else -d))
                qt = g2 * d / (rlg + r1)
                d = ps - p2  # P -> chamber 2
                r2 = sqrt(rlg2 + c4 * (d if d >= 0.0 else -d))
                q2 = g2 * d / (rlg + r2)
                q1 = -qt
                qs = q2
                rs = r2
        else:
            q1 = q2 = qs = qt = 0.0
        # chambers, eq. (2): V_j/beta*dp_j/dt = Q_j - dV_j/dt, plus the cross-piston leakage
        ay = area * y
        vol1 = v0 + ay
        if vol1 < v_min:
            vol1 = v_min
        vol2 = v0 - ay
        if vol2 < v_min:
            vol2 = v_min
        ql = leak * (p1 - p2)
        sv = area * v
        bv1 = beta / vol1
        bv2 = beta / vol2
        dz1 = bv1 * (q1 - ql - sv)
        dz2 = bv2 * (q2 + ql + sv)
        # load, eq. (1) with h = Coulomb + Stribeck (smooth), plus end stops
        th = tanh(v * inv_vt)
        w = v * inv_vs
        fd = fc + dfs * exp(-w * w)
        ff = b * v + fd * th
        stop = y > half or y < nhalf
        fst = end_stop_force(y, v, half, ks, cs) if stop else 0.0
        a = (area * (p1 - p2) - ff + fst) * inv_m - g_load
        # supply node: pressure-compensated pump, relief valve, accumulator + line volume
        if ps < ps_nominal:
            qp = kpump * (ps_nominal - ps)
            if qp > qmax:
                qp = qmax
        else:
            qp = 0.0
        if ps > prel:
            qp -= krel * (ps - prel)
        cap = c_line
        if ps > p0:
            cap += vacc_n * (p0 / ps) ** inv_n / ps  # gas V(p)/(n*p), polytropic
        dzs = (qp - qs) / cap
        # return node: lumped line compliance, laminar return resistance to the reservoir
        dzt = (qt - (pt - pt_nominal) * inv_rret) * inv_ct
        if not mode:
            return a, dz1, dz2, dzs, dzt, 0.0
        # stiffness estimate for the guard: friction slope, friction reversal, end stop,
        # chambers and supply node (d(path flow)/d(dp) = g/r, exact from the closed form)
        lam = (fd * inv_vt * (1.0 - th * th) + b) * inv_m
        lc = CROSSING_GAIN * (a if a > 0.0 else -a) / ((v if v > 0.0 else -v) + vt)
        if lc > lam:
            lam = lc
        if stop and lam_stop > lam:
            lam = lam_stop
        gs = kpump + (krel if ps > prel else 0.0)
        if g > 0.0:  # path slope g/r (r >= rl*g; the max() only guards an underflow of r)
            lc = bv1 * g / (r1 if r1 > rlg else rlg)
            if lc > lam:
                lam = lc
            lc = bv2 * g / (r2 if r2 > rlg else rlg)
            if lc > lam:
                lam = lc
            gs += g / (rs if rs > rlg else rlg)
        lc = gs / cap
        if lc > lam:
            lam = lc
        if mode == 1:
            return a, dz1, dz2, dzs, dzt, lam
        void = 0.0
        if z1 < pcav:
            void += vol1 / beta * (pcav - z1)
        if z2 < pcav:
            void += vol2 / beta * (pcav - z2)
        if zs < pcav:
            void += cap * (pcav - zs)
        if zt < pcav:
            void += c_tank * (pcav - zt)
        self.detail = (p1, p2, ps, pt, q1, q2, qs, qt, ql, ff, fst, void)
        return a, dz1, dz2, dzs, dzt, lam


def make_derivative(p: PlantParams) -> FullModelDerivative:
    """The full model's right-hand side for ``p`` (``FullModelDerivative``)."""
    return FullModelDerivative(p)


def supply_equilibrium(p: PlantParams) -> float:
    """Supply pressure at zero demand: pump flow = relief flow (the setting if relief is higher)."""
    sl = p.supply_line
    ps_nominal, prel = p.ps_nominal, sl.relief_pressure
    if prel >= ps_nominal:
        return ps_nominal
    qmax = sl.pump_flow_max
    kpump, krel = qmax / sl.compensator_droop, qmax / sl.relief_override
    lo, hi = prel, ps_nominal  # pump(ps) - relief(ps) is decreasing: bisect
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        if min(qmax, kpump * (ps_nominal - mid)) - krel * (mid - prel) > 0.0:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


class FullModelPlant(PlantBase):
    """The full nonlinear plant (see module docstring); implements ``sim_bus.plant.Plant``."""

    KIND = "full"
    DEFAULT_SUBSTEPS = 4  # from the convergence study in docs/plant.md

    def _make_derivative(self, params: PlantParams) -> Derivative:
        return make_derivative(params)

    def _initial_state(self, y0: float) -> State:
        p = self._params
        ps = supply_equilibrium(p)
        pt = p.pt_nominal
        dp = p.mass * p.gravity / p.area  # holds a vertical load, if any
        pm = 0.5 * (ps + pt)
        return y0, 0.0, pm + 0.5 * dp, pm - 0.5 * dp, ps, pt
