"""The receiving side of the codec: ``Receiver.decode`` checks and decodes one frame.

One receiver per receiving node (it keeps the last counter per frame ID); it never raises and
returns ``Decoded(name, status, counter, signals, frame_id)`` with a ``dbc.enums.Status``:
ID, length, CRC, alive counter, SecOC MAC and freshness, finiteness, ranges.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import NamedTuple

import can

from dbc import e2e, secoc
from dbc.enums import Status
from dbc.frames import FrameSpec, macs

SignalValue = float | int


class Decoded(NamedTuple):
    """Result of ``Receiver.decode``.

    ``signals`` (SI, without crc and counter) is filled once the CRC has passed, i.e. for
    ``OK``, ``COUNTER_*``, ``OUT_OF_RANGE`` and ``NOT_FINITE`` (for diagnosis: use only ``OK``);
    it is empty for ``CRC_ERROR``, ``WRONG_LENGTH`` and ``UNKNOWN_ID``. ``counter`` is -1 when
    not read; ``name`` is "" for an unknown ID.
    """

    name: str
    status: Status
    counter: int
    signals: dict[str, SignalValue]
    frame_id: int

    @property
    def ok(self) -> bool:
        """True when the frame may be used."""
        return self.status is Status.OK


_new_tuple = tuple.__new__


def counter_status(counter: int, last: int, max_delta: int) -> Status:
    """The alive-counter check of E2E Profile 1: OK when ``counter`` is 1..``max_delta``
    ahead of ``last``, COUNTER_REPEAT when equal, COUNTER_JUMP beyond."""
    delta = e2e.counter_delta(counter, last)
    if delta == 0:
        return Status.COUNTER_REPEAT
    if delta > max_delta:
        return Status.COUNTER_JUMP
    return Status.OK


class Receiver:
    """Receiving side: checks ID, length, CRC, counter, MAC and ranges; never raises.

    With a SecOC key the secured frame's counter check is the freshness check: its FV is the
    next value above the last authenticated one (``fv``) with the frame's counter as low bits,
    at most ``E2EMaxDeltaCounter`` ahead, and its MAC must verify with it. A verified
    ``SECOC_SYNC`` decodes as OK; whether to ``adopt`` it is the receiving node's decision.
    """

    def __init__(self, frames: Mapping[int, FrameSpec], secoc_key: bytes | None = None,
                 secured_id: int = -1, sync_id: int = -1) -> None:
        self._frames = frames
        self._last: dict[int, int] = {}
        self._key = secoc_key
        self._macs = macs(secoc_key, frames.values())
        self._secured_id = secured_id if secoc_key is not None else -1
        self._sync_id = sync_id
        self.fv: int | None = None  # FV of the last authenticated secured frame
        self._base: int | None = None  # adopted sync: the secured frame's FV is >= this

    @property
    def secured(self) -> bool:
        """True when this receiver checks MACs."""
        return self._key is not None

    def adopt(self, fv_high: int) -> bool:
        """Take a verified ``SECOC_SYNC``'s ``fv_high`` as the sender's new session: the next
        secured frame may carry any FV from ``fv_high * 16`` on (its MAC decides). Refused
        (False) unless above the last authenticated FV: an old session is a replay."""
        base = fv_high << secoc.COUNTER_BITS
        if self.fv is not None and base + secoc.COUNTER_MASK <= self.fv:
            return False
        self._base = base if self.fv is None else max(base, self.fv + 1)
        return True

    def _fresh(self, spec: FrameSpec, data: bytes | bytearray, counter: int, tag: int
               ) -> Status:
        """Freshness and MAC of the secured frame; FV moves on only when the MAC verifies."""
        mac = self._macs[spec.frame_id]
        payload = data[1:spec.mac_index]
        fv = self.fv
        base = self._base
        if fv is not None:
            delta = (counter - fv) & secoc.COUNTER_MASK
            if delta == 0 and base is None:
                return Status.COUNTER_REPEAT
            if 0 < delta <= spec.max_delta:
                candidate = fv + delta
                if mac(candidate, payload) == tag:
                    self.fv = candidate
                    self._base = None
                    return Status.OK
                if base is None:
                    return Status.AUTH_ERROR
            elif base is None:
                return Status.COUNTER_JUMP
        elif base is None:
            return Status.NO_FRESHNESS
        candidate = secoc.fv_at_or_after(base, counter)
        if mac(candidate, payload) == tag:
            self.fv = candidate
            self._base = None
            return Status.OK
        return Status.AUTH_ERROR

    def reset(self) -> None:
        """Forget the counter history (after a timeout or a restart of the sender)."""
        self._last.clear()

    def decode(self, msg: can.Message) -> Decoded:
        """Check and decode one frame."""
        frame_id = msg.arbitration_id
        spec = self._frames.get(frame_id)
        if spec is None or msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            return Decoded("", Status.UNKNOWN_ID, -1, {}, frame_id)
        name = spec.name
        data: bytes | bytearray = msg.data
        if data is None or len(data) != spec.length or msg.dlc != spec.length:
            return Decoded(name, Status.WRONG_LENGTH, -1, {}, frame_id)
        # the one decode path: signals, raw E2E signals and the range check in one call
        signals, raw, in_range = spec.unpack(data)
        if raw[0] != spec.crc(data):
            return Decoded(name, Status.CRC_ERROR, -1, {}, frame_id)
        counter = raw[1]
        tag = raw[2] if spec.mac_index >= 0 else 0

        status = Status.OK
        if spec.mac_index >= 0:
            if frame_id == self._secured_id:
                status = self._fresh(spec, data, counter, tag)  # type: ignore[arg-type]
            elif self._key is not None:  # a sync-like frame: over the FV it announces
                fv = signals[spec.payload[0]] << secoc.COUNTER_BITS  # type: ignore[operator]
                if self._macs[frame_id](fv, data[1:spec.mac_index]) != tag:
                    status = Status.AUTH_ERROR
        last = self._last.get(frame_id)
        # with a key, a frame with a MAC has its freshness checked instead (secured frame:
        # above; sync: by adopt); after a failed MAC there is nothing to check
        by_counter = status is Status.OK and not (spec.mac_index >= 0 and self._key is not None)
        if by_counter and last is not None:  # a jump resynchronises, as E2E Profile 1 does
            status = counter_status(counter, last, spec.max_delta)
        if status is not Status.AUTH_ERROR:
            self._last[frame_id] = counter
        if status is Status.OK:
            for key in spec.ieee:
                if not math.isfinite(signals[key]):  # type: ignore[arg-type]
                    status = Status.NOT_FINITE
                    break
        if status is Status.OK and not in_range:
            status = Status.OUT_OF_RANGE
        # tuple.__new__ as namedtuple's own _make does, without its Python-level __new__
        return _new_tuple(Decoded, (name, status, counter, signals, frame_id))  # type: ignore
