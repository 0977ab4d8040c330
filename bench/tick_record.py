"""What one control tick logs, named: ``TickRecord``, whose fields are the log's columns.

The first fields are ``bench.logfile.TICK_COLUMNS``; ``telemetry`` holds the controller's
``rac_core.controller.TELEMETRY`` values, the log's ``CONTROLLER_COLUMNS``: a log row is
``(*rec[:-1], *rec.telemetry)``.
"""

from __future__ import annotations

from typing import NamedTuple


class TickRecord(NamedTuple):
    """One tick: reference and state at the sample time t, command, pressures, telemetry."""

    t: float  # [s]
    y_d: float  # reference position [m], velocity, acceleration
    y: float  # the position the controller used (estimate, or truth in full-state mode) [m]
    v_d: float
    v: float
    a_d: float
    a: float
    u: float  # valve command sent [V]
    p1: float  # chamber pressures [Pa]
    p2: float
    ps: float  # supply pressure [Pa]
    pt: float  # tank pressure [Pa]
    telemetry: tuple[float, ...]  # the controller's, in TELEMETRY order (nan: none)
