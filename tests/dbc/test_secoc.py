"""SecOC primitives (dbc/secoc.py) and the codec's MAC, freshness and sync on VALVE_CMD."""

from __future__ import annotations

import hashlib

import can
import pytest

from dbc import secoc
from dbc.codec import Codec
from dbc.enums import Status
from dbc.frames import EncodeError

KEY = bytes(range(16))
OTHER_KEY = bytes(range(1, 17))
PAYLOAD = bytes([1, 2, 3, 4])


def test_mac_known_answer_and_its_input_layout() -> None:
    """data ID low byte first, FV as 8 big-endian bytes, then the payload bytes."""
    tag = secoc.Mac(KEY, 0x1010)(0x0123456789ABCDEF, PAYLOAD)
    assert tag == 0x179142
    h = hashlib.blake2s(key=KEY, digest_size=3)
    h.update(bytes([0x10, 0x10]) + bytes.fromhex("0123456789abcdef") + PAYLOAD)
    assert tag == int.from_bytes(h.digest(), "big")
    assert secoc.Mac(KEY, 0x1081, 2)(0x10, PAYLOAD + b"\x05") == 23088


@pytest.mark.parametrize("change", ["payload", "key", "fv", "data_id"])
def test_mac_fails_on_tamper_wrong_key_wrong_freshness(change: str) -> None:
    fv, data_id, key, payload = 1000, 0x1010, KEY, PAYLOAD
    tag = secoc.Mac(key, data_id)(fv, payload)
    if change == "payload":
        payload = bytes([1, 2, 3, 5])
    elif change == "key":
        key = OTHER_KEY
    elif change == "fv":
        fv += 16  # same low 4 bits: the alive counter alone cannot tell
    else:
        data_id = 0x1020
    assert secoc.Mac(key, data_id)(fv, payload) != tag
    assert secoc.Mac(KEY, 0x1010)(1000, PAYLOAD) == tag


def test_freshness_reconstruction_from_the_low_bits() -> None:
    assert secoc.next_fv(0x1F, 0x0) == 0x20  # 15 -> 0 wraps into the next block
    assert secoc.next_fv(0x20, 0x2) == 0x22
    assert secoc.next_fv(0x20, 0x0) == 0x30  # a repeat: 16 ahead, never the same FV
    assert secoc.fv_at_or_after(0x20, 0x0) == 0x20
    assert secoc.fv_at_or_after(0x25, 0x3) == 0x33
    assert secoc.initial_fv(secoc.FV_EPOCH_S + 2.5) == 2500
    assert secoc.initial_fv(secoc.FV_EPOCH_S + 10.0) > secoc.initial_fv(secoc.FV_EPOCH_S + 9.0)


@pytest.mark.parametrize("key", [b"short", bytes(33), "0" * 32])
def test_bad_keys_are_refused(key) -> None:
    with pytest.raises(secoc.SecocError, match=r"16\.\.32 bytes"):
        secoc.check_key(key)


# -- the codec --------------------------------------------------------------------------------


def _session(fv: int = 0x1234_5670, key: bytes = KEY) -> tuple[Codec, object]:
    tx = Codec.load(secoc_key=key, fv=fv)
    rx = Codec.load(secoc_key=KEY).receiver()
    return tx, rx


def _adopt(tx: Codec, rx) -> None:
    sync = rx.decode(tx.encode_secoc_sync())
    assert sync.ok and sync.name == "SECOC_SYNC"
    assert rx.adopt(sync.signals["sync_fv_high"])


def test_valve_command_with_mac_round_trips_and_the_value_is_unchanged() -> None:
    tx, rx = _session()
    plain = Codec.load()
    _adopt(tx, rx)
    for i, u in enumerate((0.0, 1.2345, -9.9995, 10.0)):
        msg = tx.encode_valve_command(u, fb_counter=i)
        ref = plain.encode_valve_command(u, fb_counter=i)
        assert msg.dlc == 8 and msg.data[2:5] == ref.data[2:5]  # command, fb_counter bytes
        r = rx.decode(msg)
        assert r.ok and r.signals == plain.receiver().decode(ref).signals
        assert rx.fv == 0x1234_5670 + i
    assert tx.freshness == 0x1234_5674 and tx.next_counter("VALVE_CMD") == 4


def test_no_command_is_accepted_before_a_sync() -> None:
    tx, rx = _session()
    assert rx.decode(tx.encode_valve_command(1.0)).status is Status.NO_FRESHNESS


def test_forged_tampered_and_wrong_key_commands_fail_the_mac() -> None:
    tx, rx = _session()
    _adopt(tx, rx)
    assert rx.decode(tx.encode_valve_command(1.0)).ok
    forger, _ = _session(fv=tx.freshness, key=OTHER_KEY)  # same freshness, wrong key
    assert rx.decode(forger.encode_valve_command(5.0)).status is Status.AUTH_ERROR
    nokey = Codec.load()
    nokey.set_next_counter("VALVE_CMD", tx.next_counter("VALVE_CMD"))
    assert rx.decode(nokey.encode_valve_command(5.0)).status is Status.AUTH_ERROR
    assert rx.decode(tx.encode_valve_command(2.0)).ok  # the stream goes on untouched


def test_replayed_and_repeated_commands_are_rejected() -> None:
    tx, rx = _session()
    _adopt(tx, rx)
    sent = [tx.encode_valve_command(0.1 * i) for i in range(40)]
    for msg in sent[:20]:
        assert rx.decode(msg).ok
    assert rx.decode(sent[19]).status is Status.COUNTER_REPEAT
    assert rx.decode(sent[4]).status is Status.AUTH_ERROR  # 16 back: counter 1 ahead, old FV
    assert rx.decode(sent[5]).status is Status.AUTH_ERROR  # 2 ahead
    assert rx.decode(sent[10]).status is Status.COUNTER_JUMP
    assert rx.decode(sent[20]).ok


def test_a_lost_command_is_bridged_within_the_max_counter_delta() -> None:
    tx, rx = _session()
    _adopt(tx, rx)
    assert rx.decode(tx.encode_valve_command(0.0)).ok
    tx.encode_valve_command(0.0)  # lost
    assert rx.decode(tx.encode_valve_command(0.0)).ok
    tx.encode_valve_command(0.0)
    tx.encode_valve_command(0.0)  # two lost: beyond E2EMaxDeltaCounter 2
    assert rx.decode(tx.encode_valve_command(0.0)).status is Status.COUNTER_JUMP


def test_sync_mac_and_adoption_of_a_new_session_only_above_the_last_freshness() -> None:
    tx, rx = _session()
    _adopt(tx, rx)
    assert rx.decode(tx.encode_valve_command(0.0)).ok
    forged = Codec.load(secoc_key=OTHER_KEY, fv=tx.freshness + 1000).encode_secoc_sync()
    assert rx.decode(forged).status is Status.AUTH_ERROR
    old = Codec.load(secoc_key=KEY, fv=0x1000)  # a recorded earlier session
    assert not rx.adopt(rx.decode(old.encode_secoc_sync()).signals["sync_fv_high"])
    assert not rx.decode(old.encode_valve_command(0.0)).ok
    new = Codec.load(secoc_key=KEY, fv=tx.freshness + 12_345)  # the controller restarted
    _adopt(new, rx)
    assert rx.decode(new.encode_valve_command(3.0)).ok
    assert rx.fv == tx.freshness + 12_345


def test_sync_needs_a_key_and_a_codec_without_one_ignores_the_mac() -> None:
    with pytest.raises(EncodeError, match="SecOC is off"):
        Codec.load().encode_secoc_sync()
    tx, _ = _session()
    plain_rx = Codec.load().receiver()
    r = plain_rx.decode(tx.encode_valve_command(1.0))
    assert r.ok and "mac" not in r.signals
    bad = can.Message(arbitration_id=0x010, is_extended_id=False, data=bytes(8))
    assert plain_rx.decode(bad).status is Status.CRC_ERROR
