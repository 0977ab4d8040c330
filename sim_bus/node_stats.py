"""The simulator node's counters: what ``SimNode.stats()`` and its console line report.

``NodeStats`` is a base of ``SimNode``: ``_init_stats`` sets the plain counters the node's
receiving, sending and ticking code increments; the rest reads the node's state (the attributes
annotated below) and its ``CommandGate``'s and fault injector's counters.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from typing import TYPE_CHECKING

from dbc.enums import Status

if TYPE_CHECKING:
    from canbus.spin import AdaptiveSpin
    from sim_bus.command_gate import CommandGate
    from sim_bus.faults import FaultInjector


class NodeStats:
    """Counters of a ``SimNode``; ``stats()`` returns them all, ``status_line()`` the console's."""

    # the node's state read here
    k: int
    dt: float
    lockstep: bool
    latency_s: float
    secured: bool
    command: float
    feedback: tuple[float, float, float, float, float]
    gate: CommandGate
    faults: FaultInjector | None
    lockstep_spin: AdaptiveSpin
    ticks_caught_up: int
    arrival_latencies: deque[float]
    applied_latencies: deque[float]
    command_age_ticks: int
    max_command_age_ticks: int
    _clock: Callable[[], float]

    def _init_stats(self, clock: Callable[[], float]) -> None:
        """The counters at 0; the frame rates measured from ``clock()`` now."""
        self.commands_ok = 0
        self.commands_stale = 0  # lockstep: valid, but fb_counter of an older POS_FB
        self.ctrl_status_rejected = 0
        self.frames_ignored = 0  # foreign frames not for us: telemetry, unknown or rogue IDs
        self.watchdog_trips = 0
        self.overruns = 0
        self.max_lateness = 0.0  # realtime: worst tick wake-up after its deadline [s]
        self.resends = 0
        self.tx_frames = 0
        self.rx_frames = 0
        self.tx_errors = 0
        self._rate_snapshot = (clock(), 0, 0)
        self._rates = (0.0, 0.0)

    @property
    def sim_time(self) -> float:
        """Simulated time of the sample being published [s]."""
        return self.k * self.dt

    @property
    def commands_rejected(self) -> dict[Status, int]:
        """VALVE_CMD rejections by status (``CommandGate``)."""
        return self.gate.rejected

    @property
    def syncs_adopted(self) -> int:
        return self.gate.syncs_adopted

    @property
    def syncs_refused(self) -> int:
        return self.gate.syncs_refused

    @property
    def syncs_rejected(self) -> int:
        return self.gate.syncs_rejected

    @property
    def commands_rejected_total(self) -> int:
        return sum(self.commands_rejected.values())

    def frame_rates(self) -> tuple[float, float]:
        """(tx, rx) frames per second since the previous call (clock time)."""
        now = self._clock()
        t0, tx0, rx0 = self._rate_snapshot
        if now - t0 > 0.0:
            self._rates = ((self.tx_frames - tx0) / (now - t0), (self.rx_frames - rx0) / (now - t0))
            self._rate_snapshot = (now, self.tx_frames, self.rx_frames)
        return self._rates

    def stats(self) -> dict[str, int | float]:
        """Every counter as a number (rejections by status as ``rejected_<STATUS>``)."""
        tx, rx = self._rates
        out: dict[str, int | float] = {
            "ticks": self.k, "sim_time": self.sim_time, "commands_ok": self.commands_ok,
            "commands_rejected": self.commands_rejected_total,
            "commands_stale": self.commands_stale, "frames_ignored": self.frames_ignored,
            "ctrl_status_rejected": self.ctrl_status_rejected,
            "syncs_adopted": self.syncs_adopted, "syncs_refused": self.syncs_refused,
            "syncs_rejected": self.syncs_rejected,
            "watchdog_trips": self.watchdog_trips, "overruns": self.overruns,
            "ticks_caught_up": self.ticks_caught_up,
            "max_lateness": self.max_lateness, "resends": self.resends,
            "tx_frames": self.tx_frames, "rx_frames": self.rx_frames, "tx_errors": self.tx_errors,
            "tx_rate_hz": tx, "rx_rate_hz": rx, "command_age_ticks": self.command_age_ticks,
            "max_command_age_ticks": self.max_command_age_ticks,
            "spin_hits": self.lockstep_spin.hits, "spin_misses": self.lockstep_spin.misses,
        }
        out.update(self.latency_stats())
        for status, n in sorted(self.commands_rejected.items()):
            out[f"rejected_{status.name}"] = n
        if self.faults is not None:
            out.update(self.faults.stats())
        return out

    def latency_stats(self) -> dict[str, float]:
        """Sample-to-command latency [s]: lockstep the configured one; real time the median
        and 99th percentile, over the commands received, to their arrival and to their acting
        (NaN before any)."""
        if self.lockstep:
            return {"latency_applied_s": self.latency_s}
        out = {}
        for name, values in (("arrival", self.arrival_latencies),
                             ("applied", self.applied_latencies)):
            v = sorted(values)
            n = len(v)
            out[f"latency_{name}_s"] = v[n // 2] if n else math.nan
            out[f"latency_{name}_p99_s"] = v[min(n - 1, int(0.99 * n))] if n else math.nan
        return out

    def status_line(self) -> str:
        """One line: time, position, p1/p2, command, frame rates, problem counters."""
        y, p1, p2, _, _ = self.feedback
        tx, rx = self.frame_rates()
        return (
            f"t {self.sim_time:9.3f} s  y {y * 1e3:+8.3f} mm  p1 {p1 * 1e-5:6.2f} "
            f"p2 {p2 * 1e-5:6.2f} bar  u {self.command:+7.3f} V  tx {tx:5.0f} Hz  "
            f"rx {rx:5.0f} Hz  rej {self.commands_rejected_total}  wd {self.watchdog_trips}  "
            f"ovr {self.overruns}  resend {self.resends}"
            + (f"  auth {self.commands_rejected.get(Status.AUTH_ERROR, 0)}"
               f"/{self.syncs_rejected}" if self.secured else "")
            + (f"  faults {','.join(self.faults.active()) or '-'}" if self.faults else "")
        )
