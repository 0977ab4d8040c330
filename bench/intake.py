"""Feedback intake of the controller node: frames off the bus into its ``Feedback``.

Every received frame goes through ``Intake.frame``: trace, decode (``dbc.receiver``), keep the
values of a valid one, count it either way, and tell the supervisor of bad frames, sensor
faults and operator requests. python-can errors on receive are the supervisor's (a FAULT),
never a crash.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import can

from bench.feedback import Feedback
from bench.supervisor import Supervisor
from canbus.receive import BUS_ERRORS, drain, recv_foreign
from canbus.spin import AdaptiveSpin
from dbc.enums import Status
from dbc.receiver import Decoded, Receiver

#: An operator tool starts a new alive-counter stream per session (rac ctl): its first frame
#: may repeat or jump the counter. Such a frame is not used, and not an E2E error.
OPERATOR_RESYNC = frozenset({Status.COUNTER_REPEAT, Status.COUNTER_JUMP})
#: Frames of an operator session; PARAM_* carry their own freshness (dbc.param_auth).
OPERATOR_FRAMES = frozenset({"OPERATOR_CMD", "PARAM_SYNC", "PARAM_SET"})
PARAM_FRAMES = frozenset({"PARAM_SYNC", "PARAM_SET"})


class Intake:
    """The node's receiving side: ``fb`` holds the newest valid sample, ``sim_time`` the last
    SIM_STATUS's; ``rx_ok``/``rx_bad`` count the frames (bad ones by status name)."""

    def __init__(self, bus: can.BusABC, own_ids: frozenset[int], receiver: Receiver,
                 sup: Supervisor, fb: Feedback,
                 trace: Callable[[can.Message], None] | None = None) -> None:
        self.bus = bus
        self.own_ids = own_ids
        self.rx = receiver
        self.sup = sup
        self.fb = fb
        self.trace = trace
        self.sim_time: float | None = None
        self.rx_ok = 0
        self.rx_bad: dict[str, int] = {}
        self.tick = 0  # the loop's current tick: when a bad frame came
        self._pos_fresh = False
        # PARAM_SYNC / PARAM_SET with their bytes (the tag needs them): the loop's handler
        self.on_param: Callable[[Decoded, bytes | bytearray], None] | None = None

    def take(self, r: Decoded, now: float) -> None:
        """Keep a decoded frame's values if valid; count it either way; tell the supervisor
        of bad frames (and of feedback whose sensor status is not OK: not used)."""
        sup = self.sup
        if not r.ok:
            key = r.status.name
            self.rx_bad[key] = self.rx_bad.get(key, 0) + 1
            if not (r.name in OPERATOR_FRAMES and r.status in OPERATOR_RESYNC):
                sup.frame_error(r.status, r.name, self.tick)
            return
        self.rx_ok += 1
        s = r.signals
        name = r.name
        fb = self.fb
        if name == "POS_FB":
            if s["status"]:
                sup.sensor_status(name, s["status"])
                return
            fb.y = s["position"]
            fb.pos_counter = r.counter
            fb.t_pos = now
            fb.new_pos = self._pos_fresh = True
        elif name == "PRES_FB":
            if s["status"]:
                sup.sensor_status(name, s["status"])
                return
            fb.p1, fb.p2, fb.ps = s["p1"], s["p2"], s["ps"]
            fb.t_pres = now
            fb.new_pres = True
        elif name == "PRES_TANK_FB":
            fb.pt = s["pt"]
        elif name == "OPERATOR_CMD":
            sup.operator(s["request"])
        elif name == "SIM_STATUS":
            self.sim_time = s["sim_time"]

    def frame(self, msg: can.Message, now: float) -> Decoded:
        """One received frame: trace, decode, keep, stamp (the POS_FB's receive timestamp)."""
        if self.trace is not None:
            self.trace(msg)
        self._pos_fresh = False
        r = self.rx.decode(msg)
        self.take(r, now)
        if r.name in PARAM_FRAMES and r.signals and self.on_param is not None:
            self.on_param(r, msg.data)  # freshness and tag, not the alive counter, decide
        if self._pos_fresh:
            self.fb.pos_stamp = msg.timestamp
        return r

    def drain(self, now: float) -> None:
        """Every queued frame (own echoes skipped), without blocking; ``now``: their arrival."""
        try:
            frames = drain(self.bus, self.own_ids)
        except BUS_ERRORS as exc:
            self.sup.bus_error("receive", exc)
            return
        for msg in frames:
            self.frame(msg, now)

    def recv(self, timeout: float, spin: AdaptiveSpin | None = None) -> can.Message | None:
        """recv_foreign (busy-polling first with ``spin``: lockstep only; a real-time wait is
        timed by the fixed-rate clock); a python-can error is the supervisor's, then None."""
        try:
            return recv_foreign(self.bus, self.own_ids, timeout, spin)
        except BUS_ERRORS as exc:
            self.sup.bus_error("receive", exc)
            return None

    def has_both(self) -> bool:
        """A valid POS_FB and PRES_FB have come at some time."""
        return self.fb.t_pos > -math.inf and self.fb.t_pres > -math.inf
