"""The loop's latency on the bench, from ``[timing]``, ``[bus] bitrate`` and the DBC.

sample instant -> feedback frames queued (``sensor_s``) -> on the bus in arbitration order
(``dbc.bus_time``) -> controller (``compute_s``) -> command frame on the bus -> the valve takes
it (``valve_policy``: on arrival, or at its next cycle; ``sim_bus.latency``). ``run_latency``
is when a run's commands reach the valve after their sample (``[timing] latency``,
``--latency``: offline and lockstep), ``acting_latency`` when they act under the policy.
"""

from __future__ import annotations

from typing import NamedTuple

from bench.config import BenchConfig
from bench.errors import ConfigError
from dbc.bus_time import loop_bus_times
from dbc.codec import Codec
from sim_bus.latency import MAX_LATENCY_TICKS, applied_latency


class LoopLatency(NamedTuple):
    """The timing model's parts [s] and their sum."""

    bitrate: int
    stuffing: str
    feedback: tuple[str, ...]
    command: tuple[str, ...]
    sensor_s: float
    feedback_s: float
    compute_s: float
    command_s: float
    arrival_s: float  # sample instant to the command at the valve
    valve_policy: str
    applied_s: float  # sample instant to the command acting

    def describe(self) -> str:
        return (f"sensor {self.sensor_s * 1e6:.0f} + feedback {'+'.join(self.feedback)} "
                f"{self.feedback_s * 1e6:.0f} + compute {self.compute_s * 1e6:.0f} + command "
                f"{'+'.join(self.command)} {self.command_s * 1e6:.0f} = "
                f"{self.arrival_s * 1e6:.0f} us at {self.bitrate / 1e6:g} Mbit/s "
                f"({self.stuffing} stuffing); {self.valve_policy}: acts "
                f"{self.applied_s * 1e6:.0f} us after the sample")


def loop_latency(cfg: BenchConfig, codec: Codec | None = None) -> LoopLatency:
    """The timing model of ``cfg`` (``[timing]``, ``[bus] bitrate``, ``[loop] rate_hz``)."""
    t = cfg.timing
    dt = cfg.loop.dt
    bus = loop_bus_times(codec or Codec.load(), dt, cfg.bus.bitrate, t.stuffing)
    arrival = t.sensor_s + bus.feedback_s + t.compute_s + bus.command_s
    try:
        applied = applied_latency(arrival, t.valve_policy, dt)
    except ValueError as exc:
        raise ConfigError(f"[timing]: {exc}") from exc
    return LoopLatency(cfg.bus.bitrate, t.stuffing, bus.feedback, bus.command, t.sensor_s,
                       bus.feedback_s, t.compute_s, bus.command_s, arrival, t.valve_policy,
                       applied)


def run_latency(cfg: BenchConfig, value: float | str | None = None) -> float:
    """Sample to command at the valve [s] in a run: ``value`` (None: ``[timing] latency``) as
    seconds, the timing model's sum ("model"), or one tick ("tick")."""
    value = cfg.timing.latency if value is None else value
    dt = cfg.loop.dt
    if value == "model":
        return loop_latency(cfg).arrival_s
    if value == "tick":
        return dt
    if isinstance(value, str):
        raise ConfigError(f"latency must be seconds, 'model' or 'tick', not {value!r}")
    if not 0.0 <= value <= MAX_LATENCY_TICKS * dt:
        raise ConfigError(f"latency must be within 0..{MAX_LATENCY_TICKS} ticks, not {value} s")
    return float(value)


def acting_latency(cfg: BenchConfig, arrival_s: float, policy: str | None = None) -> float:
    """Sample to command acting [s]: ``arrival_s`` under ``policy`` (None: ``[timing]``)."""
    try:
        return applied_latency(arrival_s, policy or cfg.timing.valve_policy, cfg.loop.dt)
    except ValueError as exc:
        raise ConfigError(str(exc)) from exc
