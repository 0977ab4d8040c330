"""Feedback intake of the controller node: frames off the bus into its ``Feedback``.

Every received frame goes through ``Intake.frame``: trace, decode (``dbc.receiver``), keep the
values of a valid one, count it either way, and tell the supervisor of bad frames, sensor
faults and operator requests. python-can errors on receive are the supervisor's (a FAULT),
never a crash.

Another controller on the bus: the frames that make a controller (``WATCHED``: VALVE_CMD,
SECOC_SYNC, CTRL_STATUS) are not dropped as own echoes by ID. Each one this node sends is
remembered (``OwnFrames``); a frame on those IDs that is not one of them came from another
sender. A valid CTRL_STATUS or a SECOC_SYNC that verifies with the key is another controller:
FAULT SECOND_CONTROLLER on the next tick, on both controllers. A foreign VALVE_CMD is one too
when SecOC is off (the valve cannot tell it from ours); with SecOC on the valve checks its MAC,
and it is only counted (``rx_bad["FOREIGN_VALVE_CMD"]``), as a sync or status that fails its
checks is (``FOREIGN_<name>``).

Authenticated feedback (SecOC on, ``[secoc] feedback``; ``dbc.feedback_auth``): a PRES_FB is
held, not used, until the POS_FB after it verifies over it (both are then used together);
POS_FB's freshness, not its alive counter, decides (a forged frame does not disturb the
genuine stream). One that does not verify is not used, as if lost: the supervisor's stale
feedback detection then stops the run within its bound. Failures are counted in ``rx_bad``
(``POS_FB_AUTH_ERROR``, ``SENSOR_FV_AUTH_ERROR``, ``POS_FB_NO_FRESHNESS`` when the sensor's FV
is not known) and ``auth_errors``, not as E2E errors; before the first authenticated sample
(the sensor cannot sign for a session it has not seen yet) in ``auth_startup``.
"""

from __future__ import annotations

import contextlib
import math
from collections import deque
from collections.abc import Callable

import can

from bench.feedback import Feedback
from bench.secoc_session import SecocSession
from bench.supervisor import Supervisor
from canbus.receive import BUS_ERRORS, drain, recv_foreign
from canbus.spin import AdaptiveSpin
from dbc.enums import FaultCode, Status
from dbc.feedback_auth import INTACT, FeedbackVerifier
from dbc.receiver import Decoded, Receiver

#: An operator tool starts a new alive-counter stream per session (rac ctl): its first frame
#: may repeat or jump the counter. Such a frame is not used, and not an E2E error.
OPERATOR_RESYNC = frozenset({Status.COUNTER_REPEAT, Status.COUNTER_JUMP})
#: Frames of an operator session; PARAM_* carry their own freshness (dbc.param_auth).
OPERATOR_FRAMES = frozenset({"OPERATOR_CMD", "PARAM_SYNC", "PARAM_SET"})
PARAM_FRAMES = frozenset({"PARAM_SYNC", "PARAM_SET"})

#: The frames that make a controller: one on these IDs that this node did not send is another's.
WATCHED = ("VALVE_CMD", "SECOC_SYNC", "CTRL_STATUS")
#: A foreign frame that passed the CRC and length checks (the counter is the other's stream).
#: Frames whose use authenticated feedback decides (dbc.feedback_auth)
_AUTHENTICATED = frozenset({"POS_FB", "PRES_FB", "SENSOR_FV"})
#: The verifier's verdicts on an intact frame: not used, counted in rx_bad, not an E2E error
_AUTH_VERDICTS = frozenset({Status.AUTH_ERROR, Status.NO_FRESHNESS})
_FOREIGN_INTACT = frozenset({Status.OK, Status.COUNTER_REPEAT, Status.COUNTER_JUMP,
                             Status.NO_FRESHNESS, Status.AUTH_ERROR, Status.OUT_OF_RANGE})


class OwnFrames:
    """The frames this node sent lately on the watched IDs, to tell their echoes
    (udp_multicast returns each to its sender) from another sender's frames."""

    __slots__ = ("_count", "_recent", "_recent_max")

    def __init__(self, depth: int = 64) -> None:
        self._recent: deque[tuple[int, bytes]] = deque()
        self._count: dict[tuple[int, bytes], int] = {}
        self._recent_max = depth

    def sent(self, msg: can.Message) -> None:
        key = (msg.arbitration_id, bytes(msg.data))
        count = self._count
        count[key] = count.get(key, 0) + 1
        recent = self._recent
        recent.append(key)
        if len(recent) > self._recent_max:  # SocketCAN echoes nothing: forget the oldest
            self._forget(recent.popleft())

    def _forget(self, key: tuple[int, bytes]) -> None:
        n = self._count.get(key, 0) - 1
        if n > 0:
            self._count[key] = n
        else:
            self._count.pop(key, None)

    def echo(self, msg: can.Message) -> bool:
        """True (and forgotten) if ``msg`` is one this node sent."""
        key = (msg.arbitration_id, bytes(msg.data))
        if key not in self._count:
            return False
        self._forget(key)
        with contextlib.suppress(ValueError):
            self._recent.remove(key)
        return True


class Intake:
    """The node's receiving side: ``fb`` holds the newest valid sample, ``sim_time`` the last
    SIM_STATUS's; ``rx_ok``/``rx_bad`` count the frames (bad ones by status name)."""

    def __init__(self, bus: can.BusABC, own_ids: frozenset[int], receiver: Receiver,
                 sup: Supervisor, fb: Feedback,
                 trace: Callable[[can.Message], None] | None = None,
                 watched: dict[int, str] | None = None, secured: bool = False) -> None:
        self.bus = bus
        self.watched = watched or {}  # frame ID -> name: another sender's frames are looked at
        self.own_ids = own_ids - self.watched.keys()  # dropped by ID, unseen
        self.own = OwnFrames()  # what this node sent on the watched IDs (ControllerNode._send)
        self.secured = secured  # SecOC on: the valve authenticates VALVE_CMD itself
        self.session: SecocSession | None = None  # SecOC: the session VALVE_FV is told to
        self.rx = receiver
        self.auth: FeedbackVerifier | None = None  # authenticated feedback: the pair's tag
        self.auth_startup: dict[str, int] = {}  # ... failures before its first verified pair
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

    @property
    def auth_errors(self) -> int:
        """POS_FB and SENSOR_FV frames whose tag did not verify (0 without authentication)."""
        return self.auth.auth_errors if self.auth is not None else 0

    def _authenticate(self, r: Decoded, data: bytes | bytearray) -> Decoded:
        """Authenticated feedback: PRES_FB held; POS_FB and SENSOR_FV by their tags. The
        returned frame's status says whether the sample may be used."""
        auth = self.auth
        assert auth is not None
        name = r.name
        if name == "PRES_FB":
            if r.ok:
                auth.pressures(r, data)
            return r
        if r.status not in INTACT:
            return r
        status = auth.position(r, data) if name == "POS_FB" else auth.announce(r, data)
        if status in _AUTH_VERDICTS:  # before the first authenticated sample: the start-up
            counts = self.rx_bad if auth.fv is not None else self.auth_startup
            key = f"{name}_{status.name}"
            counts[key] = counts.get(key, 0) + 1
        return r if status is r.status else r._replace(status=status)

    def take(self, r: Decoded, now: float) -> None:
        """Keep a decoded frame's values if valid; count it either way; tell the supervisor
        of bad frames (and of feedback whose sensor status is not OK: not used)."""
        sup = self.sup
        if r.status in _AUTH_VERDICTS and r.name in _AUTHENTICATED and self.auth is not None:
            return  # authenticated feedback that did not verify: counted, lost, not E2E
        if r.name == "VALVE_FV" and self.session is not None:  # SecOC: the valve's freshness
            if r.ok:
                self.rx_ok += 1
                self.session.valve_fv(int(r.signals["valve_fv_high"]))
                return
            if r.status is Status.AUTH_ERROR:  # the session's verdict, not an E2E error
                self.session.unverified()
                self.rx_bad["VALVE_FV_AUTH_ERROR"] = self.rx_bad.get("VALVE_FV_AUTH_ERROR", 0) + 1
                return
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
            if s["pos_status"]:
                sup.sensor_status(name, s["pos_status"])
                return
            auth = self.auth
            if auth is not None:  # the verified pair: its PRES_FB is used with it
                pres = auth.pres
                assert pres is not None
                if not self._pressures(pres.signals, now):
                    return
            fb.y = s["position"]
            fb.pos_counter = r.counter
            fb.t_pos = now
            fb.new_pos = self._pos_fresh = True
        elif name == "PRES_FB":
            if self.auth is None:
                self._pressures(s, now)
        elif name == "PRES_TANK_FB":
            fb.pt = s["pt"]
        elif name == "OPERATOR_CMD":
            sup.operator(s["request"])
        elif name == "SIM_STATUS":
            self.sim_time = s["sim_time"]

    def _pressures(self, s: dict, now: float) -> bool:
        """A valid PRES_FB's values into the feedback; False if its sensor status is not OK."""
        if s["pres_status"]:
            self.sup.sensor_status("PRES_FB", s["pres_status"])
            return False
        fb = self.fb
        fb.p1, fb.p2, fb.ps = s["p1"], s["p2"], s["ps"]
        fb.t_pres = now
        fb.new_pres = True
        return True

    def foreign(self, msg: can.Message, name: str) -> None:
        """A frame on a watched ID that this node did not send (see the module docstring)."""
        r = self.rx.decode(msg)
        if r.status in _FOREIGN_INTACT and (
                name == "CTRL_STATUS" or (name == "SECOC_SYNC" and r.ok)
                or (name == "VALVE_CMD" and not self.secured)):
            what = {"CTRL_STATUS": "a CTRL_STATUS", "SECOC_SYNC": "a SECOC_SYNC with our key",
                    "VALVE_CMD": "a VALVE_CMD (SecOC off: the valve cannot tell it from ours)"}
            self.sup.report(FaultCode.SECOND_CONTROLLER, f"another controller on the bus: "
                            f"{what[name]} that this one did not send")
            key = "SECOND_CONTROLLER"
        else:
            key = f"FOREIGN_{name}"
        self.rx_bad[key] = self.rx_bad.get(key, 0) + 1

    def frame(self, msg: can.Message, now: float) -> Decoded | None:
        """One received frame: trace, decode, keep, stamp (the POS_FB's receive timestamp);
        None for this node's own echo on a watched ID, or another sender's frame there."""
        name = self.watched.get(msg.arbitration_id)
        if name is not None:
            if not self.own.echo(msg):
                if self.trace is not None:
                    self.trace(msg)
                self.foreign(msg, name)
            return None
        if self.trace is not None:
            self.trace(msg)
        self._pos_fresh = False
        r = self.rx.decode(msg)
        if self.auth is not None and r.name in _AUTHENTICATED:
            r = self._authenticate(r, msg.data)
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
