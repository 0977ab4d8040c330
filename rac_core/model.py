"""The paper's control-design model: known cylinder data, psi1, psi2, Psi and the theta mapping.

Equation numbers are the paper's (``shared/paper``); corrections follow ``docs/controller.md``.
Everything here is plain-float math, cheap enough for the 1 kHz path. Supply and tank
pressure are ``ps`` and ``pt`` (the DBC's names; the paper's p_p and p_T).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

BAR = 1.0e5  # Pa per bar


@dataclass(frozen=True, slots=True)
class CylinderModel:
    """Parameters the controller treats as known (paper sec. 3: S, M, V0 fixed and known).

    Attributes are SI: mass [kg], area [m^2], dead_volume [m^3] per side, stroke [m],
    alpha: the valve's known flow factor of eq. (4), lumped with eta (see rac-notes).
    """

    mass: float = 17.0
    area: float = 1.0e-3
    dead_volume: float = 3.5e-5
    stroke: float = 0.33
    alpha: float = 0.085

    @property
    def v0(self) -> float:
        """Chamber volume at mid-stroke, V0 = VD + S*l/2 [m^3] (eq. 2)."""
        return self.dead_volume + self.area * self.stroke / 2.0

    @property
    def c(self) -> float:
        """c = V0/S [m]; the paper's "+ l/2" double-counts the stroke (V0 already holds it)."""
        return self.v0 / self.area

    def omega_h(self, beta: float) -> float:
        """Hydraulic natural frequency at centre, sqrt(2*beta*S^2/(M*V0)) [rad/s]."""
        return math.sqrt(2.0 * beta * self.area**2 / (self.mass * self.v0))


def psi1(p1: float, ps: float, pt: float, u: float, alpha: float) -> float:
    """psi1 of eq. (4): sqrt of the active orifice drop on side 1, sign(u) with sign(0) = +1.

    The sign(p_p - p_j) factors are kept (the paper drops them under (5)) so the value stays
    defined, and correctly signed, if a pressure leaves the band.
    """
    d = ps - p1 if u >= 0.0 else p1 - pt
    return alpha * math.copysign(math.sqrt(abs(d)), d)


def psi2(p2: float, ps: float, pt: float, u: float, alpha: float) -> float:
    """psi2 of eq. (4) for side 2 (flows out to tank when u >= 0)."""
    d = p2 - pt if u >= 0.0 else ps - p2
    return alpha * math.copysign(math.sqrt(abs(d)), d)


def big_psi(
    y: float, p1: float, p2: float, ps: float, pt: float, u: float, m: CylinderModel
) -> float:
    """Psi = (c - y)*psi1 + (c + y)*psi2 (eqs. 8-9); > 0 inside the pressure band (5)."""
    c = m.c
    return (c - y) * psi1(p1, ps, pt, u, m.alpha) + (c + y) * psi2(p2, ps, pt, u, m.alpha)


def theta_from_physical(
    eta: float, beta: float, b: float, m: CylinderModel
) -> tuple[float, float, float]:
    """theta1 = beta*eta/M, theta2 = V0*beta/M, theta3 = b/M (definitions below eq. 9)."""
    return beta * eta / m.mass, m.v0 * beta / m.mass, b / m.mass


def physical_from_theta(
    theta1: float, theta2: float, theta3: float, m: CylinderModel
) -> tuple[float, float, float]:
    """Inverse mapping for reporting (paper Figs. 7-9): eta, beta, b."""
    return theta1 * m.v0 / theta2, theta2 * m.mass / m.v0, theta3 * m.mass
