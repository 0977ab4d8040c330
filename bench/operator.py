"""The operator's side of a parameter change (``rac ctl set``, the panel): one session's
PARAM_SYNC and PARAM_SET on a bus, and the controller's PARAM_ACK."""

from __future__ import annotations

import time
from collections.abc import Callable

import can

from bench.errors import BusError
from canbus.receive import BUS_ERRORS, recv_foreign
from dbc.codec import Codec
from dbc.enums import ParamResult
from dbc.param_auth import ACK, ParamSigner, decode_ack
from dbc.receiver import Decoded

NODE = "OPERATOR"


def send_param(bus: can.BusABC, signer: ParamSigner, index: int, value: float,
               sync: bool = True) -> None:
    """PARAM_SYNC (a new session's first frame) and PARAM_SET; a bus error is a BusError."""
    frames = ([signer.sync()] if sync else []) + [signer.set(index, value)]
    for msg in frames:
        try:
            bus.send(msg)
        except BUS_ERRORS as exc:
            raise BusError(f"{msg.arbitration_id:#x} not sent: {type(exc).__name__}: {exc}"
                           ) from exc


def listen(bus: can.BusABC, codec: Codec, timeout_s: float,
           take: Callable[[Decoded], bool],
           clock: Callable[[], float] = time.monotonic) -> bool:
    """Hand each valid frame from the others to ``take`` until it returns True (then True)
    or ``timeout_s`` passes (False); a python-can error is a BusError."""
    rx = codec.receiver()
    own = codec.ids_sent_by(NODE)
    deadline = clock() + timeout_s
    while (left := deadline - clock()) > 0.0:
        try:
            msg = recv_foreign(bus, own, left)
        except BUS_ERRORS as exc:
            raise BusError(f"CAN receive failed: {type(exc).__name__}: {exc}") from exc
        if msg is None:
            return False
        r = rx.decode(msg)
        if r.ok and take(r):
            return True
    return False


def wait_ack(bus: can.BusABC, codec: Codec, index: int, timeout_s: float,
             clock: Callable[[], float] = time.monotonic
             ) -> tuple[ParamResult, float] | None:
    """The first valid PARAM_ACK for parameter ``index`` within ``timeout_s``: (result, the
    value in effect after it); None if none came."""
    got: list[tuple[ParamResult, float]] = []

    def take(r: Decoded) -> bool:
        if r.name == ACK:
            i, result, value = decode_ack(r)
            if i == index:
                got.append((result, value))
        return bool(got)

    listen(bus, codec, timeout_s, take, clock)
    return got[0] if got else None
