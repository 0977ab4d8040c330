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


def wait_ack(bus: can.BusABC, codec: Codec, index: int, timeout_s: float,
             clock: Callable[[], float] = time.monotonic
             ) -> tuple[ParamResult, float] | None:
    """The first valid PARAM_ACK for parameter ``index`` within ``timeout_s``: (result, the
    value in effect after it); None if none came."""
    rx = codec.receiver()
    own = codec.ids_sent_by(NODE)
    deadline = clock() + timeout_s
    while (left := deadline - clock()) > 0.0:
        try:
            msg = recv_foreign(bus, own, left)
        except BUS_ERRORS as exc:
            raise BusError(f"CAN receive failed: {type(exc).__name__}: {exc}") from exc
        if msg is None:
            return None
        r = rx.decode(msg)
        if r.ok and r.name == ACK:
            i, result, value = decode_ack(r)
            if i == index:
                return result, value
    return None
