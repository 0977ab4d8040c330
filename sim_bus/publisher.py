"""The simulator's frames of one tick, and which tick each POS_FB alive counter came from.

Per publication of tick k: SIM_STATUS on its DBC cycle and on every re-send (``sim_time =
k*dt``; the node keeps its signals; with SecOC, VALVE_FV and SENSOR_FV just before it, and
SENSOR_FV also after a new controller session), PRES_TANK_FB on its decimation, then PRES_FB
and POS_FB (with SecOC, ``signer`` tags POS_FB over both: ``dbc.feedback_auth``).
A value outside its DBC range is sent clamped, with status OUT_OF_RANGE. Frames go out through
``send`` (the node's: the fault injector's, or the bus).
"""

from __future__ import annotations

from collections.abc import Callable

import can

from dbc.codec import Codec
from dbc.enums import SensorStatus
from dbc.feedback_auth import FeedbackSigner

#: each feedback frame's sensor status signal
_STATUS = {"POS_FB": "pos_status", "PRES_FB": "pres_status", "PRES_TANK_FB": "tank_status"}


class FeedbackPublisher:
    """Builds and sends a tick's frames; ``expected_fb`` is the last POS_FB's alive counter."""

    def __init__(self, codec: Codec, dt: float, send: Callable[[can.Message], None],
                 valve_fv: Callable[[], int] | None = None,
                 signer: FeedbackSigner | None = None) -> None:
        self.codec = codec
        self.signer = signer
        self._valve_fv = valve_fv if codec.secured else None  # SecOC: VALVE_FV with the status
        self.dt = dt
        self._send = send
        self.status_every = max(1, round(codec.frame("SIM_STATUS").cycle_time / dt))
        self.tank_every = max(1, round(codec.frame("PRES_TANK_FB").cycle_time / dt))
        self._pos_range = codec.frame("POS_FB").clamps
        self._pres_range = codec.frame("PRES_FB").clamps
        self._tank_range = codec.frame("PRES_TANK_FB").clamps
        self.expected_fb = -1  # lockstep: fb_counter the next command must carry
        self.pos_tick = [-1] * 16  # tick at which the POS_FB with each alive counter went out
        self.pos_time = [0.0] * 16  # clock time of that tick's sample

    def status_due(self, k: int, resend: bool) -> bool:
        return resend or k % self.status_every == 0

    def publish(self, k: int, fb: tuple[float, float, float, float, float],
                status: dict[str, float | int], now: float, resend: bool = False) -> None:
        """Tick k's frames for the sample ``fb`` = (y, p1, p2, ps, pt) taken at ``now``."""
        y, p1, p2, ps, pt = fb
        send = self._send
        if self.status_due(k, resend):
            if self._valve_fv is not None:
                send(self.codec.encode_valve_fv(self._valve_fv()))
            if self.signer is not None and self.signer.challenge_high:  # a session to sign for
                send(self.signer.announce())
            status["sim_time"] = k * self.dt
            send(self.codec.encode("SIM_STATUS", status, saturate=True))
        if k % self.tank_every == 0:
            send(self._encode("PRES_TANK_FB", {"tank_status": SensorStatus.OK, "pt": pt},
                              self._tank_range))
        signer = self.signer
        if signer is not None and signer.announce_due:  # a new session: where FV stands
            send(signer.announce())
        pres = self._encode("PRES_FB", {"pres_status": SensorStatus.OK, "p1": p1, "p2": p2,
                                        "ps": ps}, self._pres_range)
        send(pres)
        counter = self.codec.next_counter("POS_FB")
        pos = {"pos_status": SensorStatus.OK, "position": y, "pos_tag": 0}
        if signer is None:
            send(self._encode("POS_FB", pos, self._pos_range))
        else:
            send(signer.sign(lambda s: self._encode("POS_FB", s, self._pos_range), pos, pres))
        self.pos_tick[counter] = k
        self.pos_time[counter] = now
        self.expected_fb = counter

    def _encode(self, name: str, signals: dict[str, float | int],
                limits: tuple[tuple[str, float, float], ...]) -> can.Message:
        """Encode a feedback frame; values outside the DBC range clamp with OUT_OF_RANGE."""
        for key, lo, hi in limits:
            if not lo <= signals[key] <= hi:
                signals[_STATUS[name]] = SensorStatus.OUT_OF_RANGE
                return self.codec.encode(name, signals, saturate=True)
        return self.codec.encode(name, signals)
