"""Authenticated feedback: POS_FB's tag over the sample (POS_FB and PRES_FB), bound to a session.

The sensor side (``FeedbackSigner``: the simulator node, or a position sensor that hears
PRES_FB) keeps a 64-bit freshness value FV, +1 per POS_FB, whose low 4 bits are POS_FB's alive
counter (as VALVE_CMD's). Each POS_FB carries ``pos_tag``: 24 bits of keyed BLAKE2s
(``secoc.Mac``) over POS_FB's E2E data ID, FV, its bytes 1..4, bytes 1..7 of the same
sample's PRES_FB (sent just before it) and the *challenge*: the controller's session, the last
verified SECOC_SYNC's ``sync_fv_high`` * 16 (8 bytes, big-endian). ``SENSOR_FV`` announces
where FV stands (``sensor_fv_high``), tagged (16 bits) over its own FV, bytes 1..5 and the
same challenge. The challenge is taken only above the one in use, so a replayed older sync
changes nothing; before any sync the tags are over challenge 0, which no controller accepts.

The controller side (``FeedbackVerifier``) holds the newest PRES_FB and uses a pair only when
the following POS_FB's tag verifies, with the FV rebuilt from its counter (1..E2EMaxDeltaCounter
above the last authenticated one; from an adopted SENSOR_FV after a loss or at start) and the
challenge of this controller's last or previous SECOC_SYNC (the sensor takes a new one a frame
later than it is sent). A recording made under another controller session never verifies:
its challenge is another. Within a session a replayed frame carries an old FV.

The tags are not called ``mac``, so the codec's VALVE_CMD SecOC machinery leaves these frames
alone; a tag is set by encoding the frame twice through the codec (never by packing bytes).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import can

from dbc import secoc
from dbc.codec import Codec
from dbc.enums import Status
from dbc.receiver import Decoded

POS, PRES, ANNOUNCE = "POS_FB", "PRES_FB", "SENSOR_FV"
POS_TAG, ANNOUNCE_TAG, ANNOUNCE_FV = "pos_tag", "sensor_fv_tag", "sensor_fv_high"
#: Decoder outcomes of a POS_FB whose bytes are intact: its freshness is checked here instead
#: (and a value out of range counts only once the frame is authentic: a forged one is no FAULT)
INTACT = frozenset({Status.OK, Status.COUNTER_REPEAT, Status.COUNTER_JUMP, Status.OUT_OF_RANGE})


def _tag_index(codec: Codec, name: str, signal: str) -> int:
    return codec.frame(name).message.get_signal_by_name(signal).start // 8


def _challenge_bytes(fv_high: int) -> bytes:
    return (fv_high << secoc.COUNTER_BITS).to_bytes(secoc.FV_BYTES, "big")


class _Tags:
    """The two frames' MACs and where their tags start (shared by signer and verifier)."""

    def __init__(self, key: bytes, codec: Codec) -> None:
        pos, announce = codec.frame(POS), codec.frame(ANNOUNCE)
        self.pos_bytes = pos.message.get_signal_by_name(POS_TAG).length // 8
        self.announce_bytes = announce.message.get_signal_by_name(ANNOUNCE_TAG).length // 8
        self.pos = secoc.Mac(key, pos.data_id, self.pos_bytes)
        self.announce = secoc.Mac(key, announce.data_id, self.announce_bytes)
        self.i_pos = _tag_index(codec, POS, POS_TAG)
        self.i_announce = _tag_index(codec, ANNOUNCE, ANNOUNCE_TAG)


class FeedbackSigner:
    """The sensor's side: ``sign`` a POS_FB over its PRES_FB, ``announce`` SENSOR_FV.

    ``codec`` is the sending node's (its POS_FB counter is FV's low bits); ``challenge`` takes
    a verified SECOC_SYNC's ``sync_fv_high``.
    """

    def __init__(self, key: bytes, codec: Codec, now_s: float | None = None) -> None:
        self.codec = codec
        self._tags = _Tags(key, codec)
        self.fv = secoc.initial_fv(now_s) - 1  # the last POS_FB's FV
        self.challenge_high = 0  # the controller's session (0: none yet)
        self._challenge = _challenge_bytes(0)
        self.announce_due = True  # a SENSOR_FV goes out before the next POS_FB
        self.challenges_taken = 0

    def challenge(self, fv_high: int) -> bool:
        """A verified SECOC_SYNC: its session signs from now on if above the one in use."""
        if fv_high <= self.challenge_high:
            return False
        self.challenge_high = fv_high
        self._challenge = _challenge_bytes(fv_high)
        self.announce_due = True
        self.challenges_taken += 1
        return True

    def announce(self) -> can.Message:
        """SENSOR_FV: where the next POS_FB's FV stands, tagged with the session."""
        codec, tags = self.codec, self._tags
        fv_high = secoc.next_fv(self.fv, codec.next_counter(POS)) >> secoc.COUNTER_BITS
        counter = codec.next_counter(ANNOUNCE)
        signals = {ANNOUNCE_FV: fv_high, ANNOUNCE_TAG: 0}
        first = codec.encode(ANNOUNCE, signals)
        signals[ANNOUNCE_TAG] = tags.announce(
            fv_high << secoc.COUNTER_BITS, bytes(first.data[1:tags.i_announce]) + self._challenge)
        codec.set_next_counter(ANNOUNCE, counter)  # the same frame again, with its tag
        self.announce_due = False
        return codec.encode(ANNOUNCE, signals)

    def sign(self, encode: Callable[[dict[str, Any]], can.Message], signals: dict[str, Any],
             pres: can.Message) -> can.Message:
        """POS_FB of ``signals`` (``encode``: the node's own, which may clamp) with its tag
        over ``pres``, the same sample's PRES_FB."""
        codec, tags = self.codec, self._tags
        counter = codec.next_counter(POS)
        fv = secoc.next_fv(self.fv, counter)
        signals[POS_TAG] = 0
        first = encode(signals)
        signals[POS_TAG] = tags.pos(
            fv, bytes(first.data[1:tags.i_pos]) + bytes(pres.data[1:]) + self._challenge)
        codec.set_next_counter(POS, counter)
        self.fv = fv
        return encode(signals)


class FeedbackVerifier:
    """The controller's side: which POS_FB / PRES_FB pair is authentic.

    ``challenge(fv_high)`` on every SECOC_SYNC this controller sends; ``pressures`` with each
    valid PRES_FB (held, not used yet); ``position`` with each intact POS_FB returns OK when its
    tag verifies over the held PRES_FB (then both may be used; OUT_OF_RANGE when a value is),
    else AUTH_ERROR (also a replayed frame, whatever its counter), COUNTER_REPEAT (the sensor's
    own frame again) or COUNTER_JUMP (its own, after more than E2EMaxDeltaCounter - 1 lost:
    the stream resynchronises on it, as E2E Profile 1 does; the freshness, not the E2E
    counter, decides), or NO_FRESHNESS (no session or no sensor FV yet); ``announce`` with
    each intact SENSOR_FV: OK when it verifies (adopted if above the last FV), else
    AUTH_ERROR or NO_FRESHNESS.
    """

    def __init__(self, key: bytes, codec: Codec) -> None:
        self._tags = _Tags(key, codec)
        self._max_delta = codec.frame(POS).max_delta
        self._limits = codec.frame(POS).limits
        self._challenges: tuple[bytes, ...] = ()  # this controller's last two sessions' bytes
        self._highs: tuple[int, ...] = ()
        self.fv: int | None = None  # the last authenticated POS_FB's FV
        self._base: int | None = None  # adopted SENSOR_FV: the next POS_FB's FV is >= this
        self._pres: bytes | None = None  # bytes 1..7 of the held PRES_FB
        self.pres: Decoded | None = None  # the held PRES_FB
        self.auth_errors = 0  # POS_FB and SENSOR_FV whose tag does not verify
        self.announced = 0  # SENSOR_FV adopted
        self.announce_refused = 0  # SENSOR_FV verified but below the last FV (a replay)

    @property
    def session(self) -> bool:
        """True once this controller has announced a session (its tags can verify)."""
        return bool(self._challenges)

    def challenge(self, fv_high: int) -> None:
        if self._highs and self._highs[0] == fv_high:
            return
        self._highs = (fv_high, *self._highs[:1])
        self._challenges = tuple(_challenge_bytes(h) for h in self._highs)

    def pressures(self, r: Decoded, data: bytes | bytearray) -> None:
        self.pres = r
        self._pres = bytes(data[1:])

    def _verified(self, mac: secoc.Mac, fv: int, payload: bytes, tag: int) -> bool:
        last = self._challenges  # the last sync's first: one MAC a sample
        if last and mac(fv, payload + last[0]) == tag:
            return True
        return len(last) > 1 and mac(fv, payload + last[1]) == tag

    def announce(self, r: Decoded, data: bytes | bytearray) -> Status:
        """A SENSOR_FV (CRC passed): adopted when it verifies and is above the last FV."""
        if not self._challenges:
            return Status.NO_FRESHNESS
        tags = self._tags
        fv = int(r.signals[ANNOUNCE_FV]) << secoc.COUNTER_BITS
        if not self._verified(tags.announce, fv, bytes(data[1:tags.i_announce]),
                              int(r.signals[ANNOUNCE_TAG])):
            return self._failed()
        if self.fv is not None and fv + secoc.COUNTER_MASK <= self.fv:
            self.announce_refused += 1  # an older announcement (a replay): moves nothing
            return Status.OK
        self._base = fv if self.fv is None else max(fv, self.fv + 1)
        self.announced += 1
        return Status.OK

    def position(self, r: Decoded, data: bytes | bytearray) -> Status:
        """An intact POS_FB (status in ``INTACT``): may it and the held PRES_FB be used?"""
        if not self._challenges:
            return Status.NO_FRESHNESS
        tags, pres = self._tags, self._pres
        payload = bytes(data[1:tags.i_pos]) + (pres or b"")
        tag = int(r.signals[POS_TAG])
        counter = r.counter
        fv, base = self.fv, self._base
        if fv is not None:
            delta = (counter - fv) & secoc.COUNTER_MASK
            genuine = pres is not None and self._verified(tags.pos, fv + delta, payload, tag)
            if 0 < delta <= self._max_delta:
                if genuine:
                    return self._accept(r, fv + delta)
            elif genuine:  # the sensor's own frame: a duplicate, or frames lost (resync)
                if delta == 0:
                    return Status.COUNTER_REPEAT
                self.fv, self._base = fv + delta, None
                return Status.COUNTER_JUMP
            if base is None:
                return self._failed()
        elif base is None:
            return Status.NO_FRESHNESS
        candidate = secoc.fv_at_or_after(base, counter)
        if pres is not None and self._verified(tags.pos, candidate, payload, tag):
            return self._accept(r, candidate)
        return self._failed()

    def _failed(self) -> Status:
        self.auth_errors += 1
        return Status.AUTH_ERROR

    def _accept(self, r: Decoded, fv: int) -> Status:
        self.fv, self._base = fv, None
        if r.status is Status.OK:  # the codec checked the ranges
            return Status.OK
        s = r.signals
        for key, lo, hi in self._limits:  # a counter status skipped the codec's range check
            if not lo <= s[key] <= hi:
                return Status.OUT_OF_RANGE
        return Status.OK
