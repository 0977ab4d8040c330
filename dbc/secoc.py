"""Source authentication primitives in the spirit of AUTOSAR SecOC: truncated MAC, freshness.

A secured frame carries a truncated MAC over its E2E data ID (2 bytes, low byte first, as the
CRC), the full 64-bit freshness value FV (8 bytes, big-endian, as SecOC's authenticator input)
and its payload bytes. The MAC is keyed BLAKE2s (``hashlib``, in the standard library, about a
microsecond per call); AUTOSAR's CMAC-AES would need AES, which the standard library does not
have. FV is a per-sender message counter; only its low 4 bits travel in the secured frame (the
E2E alive counter), the receiver rebuilds the rest from the last FV it accepted. No frame
layout here: the DBC says where MAC and counter sit, ``codec.py`` applies it.
"""

from __future__ import annotations

import hashlib
import time

KEY_MIN_BYTES = 16  # 128 bits
KEY_MAX_BYTES = 32  # BLAKE2s' longest key
FV_BYTES = 8
COUNTER_BITS = 4  # FV bits carried in the secured frame (its alive counter)
COUNTER_MASK = (1 << COUNTER_BITS) - 1
#: FV of a session started at this wall-clock time is 0: 2025-01-01T00:00:00Z [s]
FV_EPOCH_S = 1_735_689_600


class SecocError(ValueError):
    """A key or freshness value that cannot be used."""


def check_key(key: object) -> bytes:
    """``key`` if it is a usable MAC key (16..32 bytes), else SecocError."""
    if not isinstance(key, bytes | bytearray) or not KEY_MIN_BYTES <= len(key) <= KEY_MAX_BYTES:
        n = len(key) if isinstance(key, bytes | bytearray) else type(key).__name__
        raise SecocError(f"SecOC key must be {KEY_MIN_BYTES}..{KEY_MAX_BYTES} bytes, not {n}")
    return bytes(key)


class Mac:
    """The truncated MAC (``nbytes`` bytes, as an unsigned int) of one key and data ID's frames,
    with the keyed state and the ID bytes hashed once (a copy per frame: cheaper than keying
    BLAKE2s anew)."""

    __slots__ = ("_base", "nbytes")

    def __init__(self, key: bytes, data_id: int, nbytes: int = 3) -> None:
        self.nbytes = nbytes
        self._base = hashlib.blake2s(key=check_key(key), digest_size=nbytes)
        self._base.update(bytes((data_id & 0xFF, (data_id >> 8) & 0xFF)))

    def __call__(self, fv: int, payload: bytes | bytearray) -> int:
        """The truncated MAC of a frame with freshness ``fv`` and ``payload``."""
        h = self._base.copy()
        h.update(fv.to_bytes(FV_BYTES, "big") + payload)
        return int.from_bytes(h.digest(), "big")


def next_fv(last: int, counter: int) -> int:
    """The smallest FV above ``last`` whose low bits are ``counter`` (1..16 ahead)."""
    return last + 1 + ((counter - last - 1) & COUNTER_MASK)


def fv_at_or_after(base: int, counter: int) -> int:
    """The smallest FV >= ``base`` whose low bits are ``counter`` (0..15 ahead)."""
    return base + ((counter - base) & COUNTER_MASK)


def initial_fv(now_s: float | None = None) -> int:
    """A sender's first FV: milliseconds since ``FV_EPOCH_S`` (wall clock).

    A sender at <= 1 frame per ms on average ends its session below the next session's
    start, so a receiver that stayed up can tell an old session from a new one.
    """
    t = time.time() if now_s is None else now_s
    return max(0, int((t - FV_EPOCH_S) * 1000.0))
