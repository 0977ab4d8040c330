"""CRC-8 SAE J1850 known answers and the alive counter arithmetic."""

from __future__ import annotations

import random

import pytest

from dbc import e2e

# AUTOSAR SWS CRC Library, 8-bit SAE J1850 check values (init 0xFF, xorout 0xFF).
AUTOSAR_VECTORS = [
    ("00000000", 0x59),
    ("F20183", 0x37),
    ("0FAA0055", 0x79),
    ("00FF5511", 0xB8),
    ("332255AABBCCDDEEFF", 0xCB),
    ("926B55", 0x8C),
    ("FFFFFFFF", 0x74),
]


def test_check_value_of_123456789() -> None:
    assert e2e.crc8_sae_j1850(b"123456789") == 0x4B


@pytest.mark.parametrize(("hexdata", "crc"), AUTOSAR_VECTORS)
def test_autosar_check_values(hexdata: str, crc: int) -> None:
    assert e2e.crc8_sae_j1850(bytes.fromhex(hexdata)) == crc


def test_table_matches_bitwise_definition_and_an_independent_implementation() -> None:
    def bitwise(data: bytes) -> int:
        crc = 0xFF
        for byte in data:
            crc ^= byte
            for _ in range(8):
                crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        return crc ^ 0xFF

    rng = random.Random(7)
    samples = [rng.randbytes(rng.randrange(0, 12)) for _ in range(300)]
    crccheck = pytest.importorskip("crccheck.crc")
    for data in samples:
        assert e2e.crc8_sae_j1850(data) == bitwise(data)
        assert e2e.crc8_sae_j1850(data) == crccheck.Crc8SaeJ1850.calc(data)


def test_frame_crc_is_the_crc_of_data_id_and_payload_without_the_crc_byte() -> None:
    data_id = 0x1234
    frame = bytes([0xAA, 0x05, 0x10, 0x20, 0x30])
    expected = e2e.crc8_sae_j1850(bytes([0x34, 0x12]) + frame[1:])
    assert e2e.frame_crc_function(e2e.data_id_start(data_id), 5, 0)(frame) == expected
    expected_mid = e2e.crc8_sae_j1850(bytes([0x34, 0x12]) + frame[:2] + frame[3:])
    assert e2e.frame_crc_function(e2e.data_id_start(data_id), 5, 2)(frame) == expected_mid


def test_data_id_changes_the_crc() -> None:
    frame = bytes(8)
    assert e2e.frame_crc_function(e2e.data_id_start(0x1010), 8, 0)(frame) != (
        e2e.frame_crc_function(e2e.data_id_start(0x1020), 8, 0)(frame)
    )


@pytest.mark.parametrize(
    ("counter", "last", "delta"), [(1, 0, 1), (0, 15, 1), (3, 3, 0), (2, 14, 4), (14, 15, 15)]
)
def test_counter_delta_wraps_modulo_16(counter: int, last: int, delta: int) -> None:
    assert e2e.counter_delta(counter, last) == delta
