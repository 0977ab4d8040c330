"""A reference for the E2E CRC, independent of the codec's generated one."""

from __future__ import annotations

from dbc import e2e


def reference_frame_crc(data_id: int, data: bytes | bytearray, crc_index: int) -> int:
    """CRC-8 SAE J1850 over the data ID (low byte first) and ``data`` without its CRC byte."""
    ident = bytes((data_id & 0xFF, (data_id >> 8) & 0xFF))
    return e2e.crc8_sae_j1850(ident + bytes(data[:crc_index]) + bytes(data[crc_index + 1:]))
