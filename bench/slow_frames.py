"""The controller's slower frames: CTRL_STATUS and the telemetry, each on its DBC cycle.

Tick k sends CTRL_STATUS when k is a multiple of its period (and on every state change: the
loop says so), CTRL_TELEM_TRACK, _THETA, _PHYS and _ARC one, two, three and four ticks after
theirs, so the frames of one cycle do not all go out on the same tick. THETA goes only while
the controller has thetas (the RAC's telemetry), PHYS while it has eta_hat (the RAC's, the
ARC's), ARC while it has the ARC's estimates (nan for the PID: none of them).
CTRL_TRANSITION goes on the tick of each supervisor transition, one frame each, and repeats
the last one on its cycle (eight ticks after CTRL_STATUS's). :func:`busy_ticks` marks the
ticks of a cycle on which any of them (or another periodic frame) is due, so the loop's other
ticks skip them with one lookup.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import can

from bench.supervisor import Supervisor, Transition
from dbc.codec import Codec
from rac_core.controller import TELEMETRY

_SIGMA, _TH1, _TH2, _TH3, _ETA_H, _BETA_H, _B_H, _BLOCK_H, _FC_H, _LAG_H = (
    TELEMETRY.index(n) for n in ("sigma", "th1", "th2", "th3", "eta_h", "beta_h", "b_h",
                                 "block_h", "fc_h", "lag_h"))


def busy_ticks(phases: Iterable[tuple[int, int]], max_cycle: int = 100_000) -> bytes:
    """One byte per tick of the common cycle of ``phases`` ((period, phase) in ticks): 1 where
    a frame is due (``k % period == phase``), 0 where none is; index it with ``k % len``.
    A cycle longer than ``max_cycle`` ticks gives b"\\x01" (every tick checked)."""
    phases = tuple(phases)
    cycle = math.lcm(*(p for p, _ in phases)) if phases else 1
    if cycle > max_cycle:
        return b"\x01"
    busy = bytearray(cycle)
    for period, phase in phases:
        busy[phase % period::period] = b"\x01" * (cycle // period)
    return bytes(busy)


def _finite(x: float) -> float:
    return x if math.isfinite(x) else 0.0


class SlowFrames:
    """Which slow frame is due at a tick, and its encoding (``codec.encode``, saturated)."""

    def __init__(self, codec: Codec, dt: float) -> None:
        self.codec = codec
        self.periods = {
            name: max(1, round(codec.frame(name).cycle_time / dt))
            for name in ("CTRL_STATUS", "CTRL_TELEM_TRACK", "CTRL_TELEM_THETA", "CTRL_TELEM_PHYS",
                         "CTRL_TELEM_ARC", "CTRL_TRANSITION")
        }

    def phases(self) -> tuple[tuple[int, int], ...]:
        """(period, phase) of each frame's cycle, in ticks (CTRL_TRANSITION: its repeat)."""
        p = self.periods
        return ((p["CTRL_STATUS"], 0), (p["CTRL_TELEM_TRACK"], 1 % p["CTRL_TELEM_TRACK"]),
                (p["CTRL_TELEM_THETA"], 2 % p["CTRL_TELEM_THETA"]),
                (p["CTRL_TELEM_PHYS"], 3 % p["CTRL_TELEM_PHYS"]),
                (p["CTRL_TELEM_ARC"], 4 % p["CTRL_TELEM_ARC"]),
                (p["CTRL_TRANSITION"], 8 % p["CTRL_TRANSITION"]))

    def status_due(self, k: int) -> bool:
        return k % self.periods["CTRL_STATUS"] == 0

    def status(self, sup: Supervisor, overruns: int, rx_errors: int) -> can.Message:
        """CTRL_STATUS: state, fault code and the counters."""
        return self.codec.encode("CTRL_STATUS", {
            "state": int(sup.state), "fault_code": int(sup.fault),
            "overrun_count": overruns, "rx_error_count": rx_errors,
        }, saturate=True)

    def transitions(self, k: int | None, transitions: list[Transition],
                    first: int) -> list[can.Message]:
        """CTRL_TRANSITION for each of ``transitions[first:]`` (the new ones); without new ones
        the last again when tick ``k`` is on its cycle (``k`` None: the new ones only)."""
        n = len(transitions)
        if n > first:
            return [self._transition(transitions[i], i + 1) for i in range(first, n)]
        p = self.periods["CTRL_TRANSITION"]
        if n and k is not None and k % p == 8 % p:
            return [self._transition(transitions[-1], n)]
        return []

    def _transition(self, tr: Transition, number: int) -> can.Message:
        return self.codec.encode("CTRL_TRANSITION", {
            "tr_count": number % 16, "tr_tick": tr.tick, "tr_from": int(tr.frm),
            "tr_to": int(tr.to), "tr_fault": int(tr.fault)}, saturate=True)

    def telemetry(self, k: int, e_y: float, tel: tuple[float, ...]) -> list[can.Message]:
        """The telemetry frames due at tick k: the tick's tracking error e_y = y - y_d [m] and
        the controller's latest telemetry (``TELEMETRY`` order)."""
        p = self.periods
        enc = self.codec.encode
        out = []
        if k % p["CTRL_TELEM_TRACK"] == 1 % p["CTRL_TELEM_TRACK"]:
            out.append(enc("CTRL_TELEM_TRACK", {"tracking_error": _finite(e_y),
                                                "sigma": _finite(tel[_SIGMA])}, saturate=True))
        # nan > 0 and nan == nan are False: a controller without them sends none
        if tel[_TH2] > 0.0 and k % p["CTRL_TELEM_THETA"] == 2 % p["CTRL_TELEM_THETA"]:
            out.append(enc("CTRL_TELEM_THETA", {"theta1_hat": tel[_TH1], "theta2_hat": tel[_TH2],
                                                "theta3_hat": tel[_TH3]}, saturate=True))
        if tel[_ETA_H] > 0.0 and k % p["CTRL_TELEM_PHYS"] == 3 % p["CTRL_TELEM_PHYS"]:
            out.append(enc("CTRL_TELEM_PHYS", {"eta_hat": tel[_ETA_H], "beta_hat": tel[_BETA_H],
                                               "b_hat": tel[_B_H]}, saturate=True))
        if tel[_BLOCK_H] == tel[_BLOCK_H] and k % p["CTRL_TELEM_ARC"] == 4 % p["CTRL_TELEM_ARC"]:
            out.append(enc("CTRL_TELEM_ARC", {"block_hat": tel[_BLOCK_H], "fc_hat": tel[_FC_H],
                                              "lag_hat": tel[_LAG_H]}, saturate=True))
        return out
