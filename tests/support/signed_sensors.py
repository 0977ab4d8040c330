"""Scripted sensors that sign their feedback as the simulator does (``dbc.feedback_auth``).

``SignedSensors(bus, key).sample(y, p1, p2, ps)`` returns one sample's frames: PRES_FB, then
POS_FB tagged over it and the controller's session, which it takes from the controller's
SECOC_SYNC frames on ``bus``; SENSOR_FV when a session is new and every 100 samples; until the
first session a VALVE_FV of a valve that took none (so the controller syncs at once).
"""

from __future__ import annotations

import can

from dbc.codec import Codec
from dbc.enums import SensorStatus
from dbc.feedback_auth import FeedbackSigner


class SignedSensors:
    """The sensor side of authenticated feedback for scripted tests."""

    def __init__(self, bus: can.BusABC, key: bytes | None) -> None:
        self.bus = bus
        self.codec = Codec.load(secoc_key=key)
        self.rx = self.codec.receiver()
        self.signer = FeedbackSigner(key, self.codec) if key is not None else None
        self.samples = 0

    def listen(self) -> None:
        """The controller's SECOC_SYNC frames queued on the bus: its session."""
        while (msg := self.bus.recv(0.0)) is not None:
            r = self.rx.decode(msg)
            if r.name == "SECOC_SYNC" and r.ok and self.signer is not None:
                self.signer.challenge(int(r.signals["sync_fv_high"]))

    def pos_fb(self, y: float, pres: can.Message, codec: Codec | None = None,
               signer: FeedbackSigner | None = None) -> can.Message:
        """POS_FB of ``y`` tagged over ``pres`` (``codec``, ``signer``: another sender's)."""
        codec, signer = codec or self.codec, signer or self.signer
        signals = {"pos_status": SensorStatus.OK, "position": y}
        if signer is None:
            return codec.encode_position(y)
        return signer.sign(lambda s: codec.encode("POS_FB", s), signals, pres)

    def sample(self, y: float, p1: float, p2: float, ps: float) -> list[can.Message]:
        """One sample's frames, in the order they go out."""
        self.listen()
        signer = self.signer
        out: list[can.Message] = []
        if signer is not None:
            if not signer.challenge_high and self.samples % 10 == 0:
                out.append(self.codec.encode_valve_fv(0))
            if signer.challenge_high and (signer.announce_due or self.samples % 100 == 0):
                out.append(signer.announce())
        pres = self.codec.encode_pressures(p1, p2, ps)
        out += [pres, self.pos_fb(y, pres)]
        self.samples += 1
        return out
