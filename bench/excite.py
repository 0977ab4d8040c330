"""The identification experiment `rac excite` runs: what it excites, and the limits it keeps.

Closed loop around the shipped PID (its ``full`` set: the conservative controller, no
adaptation that would fight the excitation), with two signals, each for the parameters it
makes visible:

- the reference: a Schroeder multisine (``rac_core.trajectory.MultiSine``, harmonics of
  0.5 Hz up to 27.5 Hz) scaled by its own rigorous peak bounds to stay inside ``y_max``,
  ``v_max`` and ``a_max``. Its velocities spread over 0..v_max in both directions: viscous
  friction (b v), Coulomb and static friction (each reversal, and the slow passes), and
  the block's laminar and turbulent drops (flows from 0 to S*v_max, dp = Rl Q + Rt Q|Q|);
  eta is the flow per command throughout.
- a command dither added to the PID's output: sines at 7..197 Hz, ``dither_v`` each,
  with seeded random phases. Above the position loop's bandwidth the controller does not
  cancel it: it excites the hydraulic mode (bulk modulus, ~160 Hz at mid-stroke) and the
  valve's own response (natural frequency and damping), which a reference the loop can
  follow never reaches.

The paper's single sine (``design="paper-sine"``: 10 mm at 10 rad/s, no dither) is the
comparison: one frequency, |v| <= 0.1 m/s, no content near the valve or the hydraulic mode.

Limits: the reference's bounds are checked before the run (``check``) against the stroke
(with ``margin_m`` to each end stop), the velocity the valve gives, and u_max for the
dither's peak plus the PID's need; the run's own peaks are reported after it (``peaks``),
so a run that left them is not taken for a good record.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass
from typing import Any

import numpy as np

from bench.errors import ConfigError

DESIGNS = ("multisine", "paper-sine")
DITHER_HZ = (7.0, 19.0, 41.0, 73.0, 109.0, 151.0, 197.0)
HARMONICS = (1, 2, 3, 5, 8, 13, 21, 34, 55)


@dataclass(frozen=True)
class Design:
    """One identification experiment's signals and limits [SI]."""

    design: str = "multisine"
    base_hz: float = 0.5
    y_max: float = 0.08  # peak |y_d - offset| [m]
    v_max: float = 0.15  # peak |v_d| [m/s]
    a_max: float = 8.0  # peak |a_d| [m/s^2]
    dither_v: float = 0.15  # amplitude of each dither sine [V]
    seed: int = 0  # the dither's phases
    margin_m: float = 0.02  # kept from each end stop

    def __post_init__(self) -> None:
        if self.design not in DESIGNS:
            raise ConfigError(f"design must be one of {DESIGNS}, not {self.design!r}")
        for name in ("base_hz", "y_max", "v_max", "a_max"):
            if not getattr(self, name) > 0.0:
                raise ConfigError(f"excite: {name} must be > 0")
        if not 0.0 <= self.dither_v <= 2.0:
            raise ConfigError("excite: dither_v must be within 0..2 V")

    def trajectory(self) -> str:
        return self.design

    def config_table(self) -> dict[str, Any]:
        """The ``[reference]`` override this design runs with (a `--config` fragment)."""
        if self.design == "paper-sine":
            return {"reference": {"trajectory": "paper-sine",
                                  "params": {"paper-sine": {"amplitude": 0.01, "omega": 10.0}}}}
        return {"reference": {"trajectory": "multisine", "params": {"multisine": {
            "base_hz": self.base_hz, "harmonics": list(HARMONICS), "y_max": self.y_max,
            "v_max": self.v_max, "a_max": self.a_max}}}}

    def bench_fragment(self, duration_s: float) -> str:
        """This experiment for `rac run` on the bench: the ``[reference]`` as a ``--config``
        fragment (after the bench's own config), with the command line in its header."""
        ref = self.config_table()["reference"]
        params = ref["params"][ref["trajectory"]]
        dither = (f" --dither {self.dither_v:g} --dither-seed {self.seed}" if self.dither()
                  else "")
        lines = [f"# rac excite --design {self.design}: the experiment on the bench (the "
                 "closed loop around the PID, the same reference and dither):",
                 "#   rac run --config BENCH.toml --config excite.toml --controller pid "
                 f"--gains bench{dither} --duration {duration_s:g} --trace run.blf",
                 "# then: rac identify RUN_DIR (its log.csv and meta.json) or rac identify "
                 "run.blf", "",
                 "[reference]", f'trajectory = "{ref["trajectory"]}"', "",
                 f"[reference.params.{ref['trajectory']}]"]
        lines += [f"{k} = {_toml_value(v)}" for k, v in params.items()]
        return "\n".join(lines) + "\n"

    def dither(self) -> tuple[tuple[float, float, float], ...]:
        """(amplitude [V], frequency [Hz], phase [rad]) of each dither sine (none for the
        paper sine)."""
        if self.design == "paper-sine" or self.dither_v == 0.0:
            return ()
        rng = random.Random(self.seed)
        return tuple((self.dither_v, f, rng.uniform(0.0, 2.0 * math.pi)) for f in DITHER_HZ)

    def check(self, stroke: float, u_max: float) -> None:
        """Refuse a design that would leave the stroke or take the valve to its limit."""
        if self.design == "multisine" and self.y_max > 0.5 * stroke - self.margin_m:
            raise ConfigError(f"excite: y_max {self.y_max * 1e3:g} mm leaves less than "
                              f"{self.margin_m * 1e3:g} mm to the end stops (stroke "
                              f"{stroke * 1e3:g} mm)")
        peak = self.dither_v * len(self.dither())
        if peak > 0.5 * u_max:
            raise ConfigError(f"excite: the dither's peak {peak:g} V is more than half the "
                              f"valve's {u_max:g} V (the PID needs the rest)")


def _toml_value(v: Any) -> str:
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(float(v)) if isinstance(v, float) else str(v)


def peaks(log: Any, u_max: float, stroke: float) -> dict[str, Any]:
    """What the run reached, from the logged (measured) columns, and whether it kept the
    limits: |y| inside the stroke less the margin's half, |u| below u_max."""
    y = np.asarray(log["y"])
    u = np.asarray(log["u"])
    v = np.asarray(log["v"])
    out = {"max_abs_y_m": float(np.max(np.abs(y))), "max_abs_v_m_s": float(np.max(np.abs(v))),
           "max_abs_u_v": float(np.max(np.abs(u))),
           "u_saturated_fraction": float(np.mean(np.abs(u) >= u_max))}
    out["within_limits"] = bool(out["max_abs_y_m"] < 0.5 * stroke - 0.01
                                and out["max_abs_u_v"] < u_max)
    return out
