"""What every controller of the bench implements: the ``Controller`` protocol.

The bench (``bench.control_step``) holds one of these per run and calls ``update`` once per
tick; it knows a controller only through this protocol. ``telemetry()`` returns one value per
name of ``TELEMETRY``, in that order (nan where the controller has no such quantity); the log's
controller columns and the telemetry frames come from it.
"""

from __future__ import annotations

from typing import ClassVar, Protocol

#: Longest step a law takes [ticks] (``dt`` up to this many ticks after skipped ones; the
#: bench's ``ControlStep`` caps its steps there): the supervisor's default stale_ticks (no new
#: sample for that long and the run is SAFE anyway).
MAX_STEP_TICKS = 10

#: What ``Controller.telemetry()`` returns, in order:
#: sigma (eq. 11; the PID: e_y = y - y_d [m]), the RAC's theta1..3_hat (eq. 17) and the
#: physical eta_h, beta_h, b_h derived from them (``model.physical_from_theta``);
#: the ARC's (``rac_core.arc``): block_h, the block-resistance scale [-]; fc_h, Coulomb
#: friction [N]; d_h, the lumped flow disturbance [m^3/s]; lag_h, the valve's group delay [s].
TELEMETRY: tuple[str, ...] = (
    "sigma", "th1", "th2", "th3", "eta_h", "beta_h", "b_h", "block_h", "fc_h", "d_h", "lag_h",
)  # fmt: skip


class Controller(Protocol):
    """One control law, one call per sample.

    ``hold_adaptation``: set by the bench on ticks whose data cannot be trusted (late or
    repeated samples): a law that adapts pauses its adaptation; others ignore it.
    ``missed_command``: set by the bench before ``update`` when the last command reached the
    valve after the instant it was for, so that the one before it acted over that tick
    instead: the last command minus the one that acted [V] (0 otherwise). A law may make
    that tick's volume up (the ARC); others ignore it.
    """

    hold_adaptation: bool
    missed_command: float
    #: True: the law wants the state its command will meet (the bench's delay predictor over
    #: the commands in flight, and the reference that far ahead); False: it takes the sample
    #: as it is and leads its own feed-forward (the ARC).
    PREDICTED: ClassVar[bool]

    @property
    def predicts_valve_lag(self) -> bool:
        """With PREDICTED: the prediction also runs over the valve's lag ([predictor]
        valve_lag_ticks), for a law that does not lead the valve itself. False for a law
        that subclasses ``Controller`` and does not say (the ARC: PREDICTED false)."""
        return False

    @property
    def skip_hold_s(self) -> float | None:
        """How long from skipped ticks the bench holds the adaptation [s]; None (a law that
        does not say): the bench's own hold, as after a late tick."""
        return None

    def reset(self, y0: float) -> None:
        """Back to the initial state for a run starting at position y0 [m]."""
        ...

    def update(
        self,
        ref: tuple[float, float, float, float],
        x: tuple[float, float, float],
        p: tuple[float, float, float, float],
        dt: float,
    ) -> float:
        """Valve command [V], saturated, for ref = (y_d, v_d, a_d, j_d), x = (y, v, a) and
        p = (p1, p2, supply, tank) [Pa], dt [s] since the previous call."""
        ...

    def telemetry(self) -> tuple[float, ...]:
        """The values named by ``TELEMETRY``, in its order (nan where there is none)."""
        ...

    def report(self) -> dict[str, float]:
        """End-of-run figures of the controller's own (the ARC: what the run made
        identifiable); empty for a controller that has none."""
        ...

    def bounds(self) -> dict[str, tuple[float, float]]:
        """(lower, upper) of the projection box of each adapted estimate, keyed by its
        ``TELEMETRY`` name; empty for a controller that adapts nothing."""
        ...
