"""PARAM_SYNC / PARAM_SET authentication: tag, freshness, replay, value encoding."""

from __future__ import annotations

import math

import pytest

from dbc.codec import Codec
from dbc.enums import ParamResult
from dbc.param_auth import ParamSigner, ParamVerifier, join_value, split_value

KEY = bytes(range(32))
T0 = 1.76e9  # [s] wall clock of the first session


def _verifier(key: bytes | None = KEY) -> tuple[ParamVerifier, object]:
    codec = Codec.load()
    return ParamVerifier(key, codec), codec.receiver()


def _feed(v: ParamVerifier, rx, msg):
    return v.check(rx.decode(msg), msg.data)


@pytest.mark.parametrize("value", [0.0, 150.0, -0.0125, 2.0e5, 1.7e9, 1e-9, -3.3e14])
def test_value_round_trip_to_8_digits(value: float) -> None:
    got = join_value(*split_value(value))
    assert got == pytest.approx(value, rel=1e-8, abs=1e-8)


def test_values_the_frame_cannot_carry_raise() -> None:
    for bad in (math.nan, math.inf, 1e17):
        with pytest.raises(ValueError):
            split_value(bad)


def test_a_signed_session_is_accepted_in_order() -> None:
    v, rx = _verifier()
    s = ParamSigner(KEY, now_s=T0)
    assert _feed(v, rx, s.sync()) is None and v.syncs_adopted == 1
    assert _feed(v, rx, s.set(1, 150.0)) == (ParamResult.ACCEPTED, 1, 150.0)
    assert _feed(v, rx, s.set(2, -0.001)) == (ParamResult.ACCEPTED, 2, -0.001)


def test_wrong_key_no_sync_no_key_and_tampering_are_refused() -> None:
    v, rx = _verifier()
    other = ParamSigner(b"k" * 16, now_s=T0)
    _feed(v, rx, other.sync())
    assert v.syncs_adopted == 0 and v.auth_errors == 1  # its sync does not verify
    assert _feed(v, rx, other.set(0, 1.0))[0] is ParamResult.NO_FRESHNESS
    s = ParamSigner(KEY, now_s=T0)
    _feed(v, rx, s.sync())
    msg = s.set(0, 100.0)
    msg.data[3] ^= 0x01  # the value changed on the way: CRC fixed up by an attacker
    spec = Codec.load().frame("PARAM_SET")
    msg.data[spec.crc_index] = spec.crc(msg.data)
    assert _feed(v, rx, msg)[0] is ParamResult.AUTH_ERROR
    v_off, rx_off = _verifier(None)
    assert _feed(v_off, rx_off, s.set(0, 100.0))[0] is ParamResult.NO_FRESHNESS


def test_a_replayed_session_is_refused() -> None:
    v, rx = _verifier()
    s = ParamSigner(KEY, now_s=T0)
    recorded = [s.sync(), s.set(0, 100.0)]
    for msg in recorded:
        _feed(v, rx, msg)
    later = ParamSigner(KEY, now_s=T0 + 10)
    _feed(v, rx, later.sync())
    assert _feed(v, rx, later.set(0, 120.0))[0] is ParamResult.ACCEPTED
    # the recorded session again: its sync is below the last freshness, its set fails
    assert _feed(v, rx, recorded[0]) is None and v.syncs_refused == 1
    assert _feed(v, rx, recorded[1])[0] is ParamResult.AUTH_ERROR
