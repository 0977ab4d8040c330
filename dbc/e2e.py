"""End-to-end protection primitives: CRC-8 SAE J1850 and the 4-bit alive counter.

In the spirit of AUTOSAR E2E Profile 1/11 (data ID mode "both"): the CRC runs over the two bytes
of the frame's data ID (low byte first), then over every payload byte except the CRC byte.
Unlike Profile 1 the counter uses all 16 values (0..15, 15 wraps to 0). Plain Python, table
driven; no frame layout here (the DBC says where CRC and counter sit, ``codec.py`` applies it).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

POLY = 0x1D
INIT = 0xFF
XOROUT = 0xFF
COUNTER_MODULO = 16


def _make_table(poly: int) -> tuple[int, ...]:
    """CRC-8 lookup table, MSB first (no reflection)."""
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


TABLE = _make_table(POLY)


def crc8_update(crc: int, data: bytes | bytearray) -> int:
    """Run the CRC register over ``data`` (no init, no final xor)."""
    table = TABLE
    for byte in data:
        crc = table[crc ^ byte]
    return crc


def crc8_sae_j1850(data: bytes | bytearray, init: int = INIT, xorout: int = XOROUT) -> int:
    """CRC-8 SAE J1850 of ``data``; ``crc8_sae_j1850(b"123456789") == 0x4B``."""
    return crc8_update(init, data) ^ xorout


def data_id_start(data_id: int) -> int:
    """CRC register after the data ID's two bytes (low, high): the per-frame start value."""
    return crc8_update(INIT, bytes((data_id & 0xFF, (data_id >> 8) & 0xFF)))


def frame_crc_function(start: int, length: int, crc_index: int) -> Callable[[Any], int]:
    """The E2E CRC of frames of ``length`` bytes: from ``start`` (``data_id_start``) over every
    byte but the one at ``crc_index``, as one generated expression (table lookups nested byte
    by byte, no slices, no loop): the codec's hot path."""
    expr = str(start)
    for i in range(length):
        if i != crc_index:
            expr = f"T[{expr} ^ d[{i}]]"
    return eval(f"lambda d: {expr} ^ {XOROUT}", {"T": TABLE})  # our own text, not input


def counter_delta(counter: int, last: int) -> int:
    """Forward distance from ``last`` to ``counter`` modulo 16 (0 = repeated, 1 = next)."""
    return (counter - last) % COUNTER_MODULO
