"""The DBC's reference codec: each frame's pack and unpack done by cantools itself.

``reference(codec)`` swaps every frame's generated ``pack`` and ``unpack`` (``dbc.layout``) for
functions of the same contract built on cantools' ``Message.encode``/``decode``, so one codec
on each side holds the generated path to the DBC's own library byte for byte.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from typing import Any

from dbc.codec import Codec
from dbc.frames import COUNTER_SIGNAL, CRC_SIGNAL, MAC_SIGNAL, FrameSpec


def cantools_pack(spec: FrameSpec) -> Callable[..., int]:
    """``pack(values, check, saturate) -> int`` of ``spec`` by cantools (ValueError on refusal)."""
    clamps = {name: (lo, hi) for name, lo, hi in spec.clamps}
    apart = {CRC_SIGNAL: 0, COUNTER_SIGNAL: 0} | ({MAC_SIGNAL: 0} if spec.mac_index >= 0 else {})

    def pack(values: Mapping[str, Any], check: bool, saturate: bool) -> int:
        if len(values) != len(spec.payload):
            raise KeyError
        signals = dict(apart)
        for name in spec.payload:
            value = values[name]
            if not isinstance(value, int | float) or not math.isfinite(value):
                raise ValueError
            if saturate and name in clamps:
                lo, hi = clamps[name]
                value = min(max(value, lo), hi)
            signals[name] = value
        try:
            data = spec.message.encode(signals, scaling=True, padding=False, strict=check)
        except Exception as exc:  # cantools' and bitstruct's errors: a refusal
            raise ValueError from exc
        return int.from_bytes(data, "little")

    return pack


def cantools_unpack(spec: FrameSpec) -> Callable[..., tuple[Any, ...]]:
    """``unpack(data) -> (signals, raw E2E, in range)`` of ``spec`` by cantools."""
    scaled = [s.name for s in spec.message.signals if s.name in spec.payload
              and not s.conversion.is_float
              and (s.conversion.scale != 1 or s.conversion.offset != 0)]
    apart = (CRC_SIGNAL, COUNTER_SIGNAL) + ((MAC_SIGNAL,) if spec.mac_index >= 0 else ())

    def unpack(data: bytes | bytearray) -> tuple[Any, ...]:
        signals = spec.message.decode(bytes(data), decode_choices=False, scaling=True,
                                      allow_excess=False)
        assert isinstance(signals, dict)
        raw = tuple(signals.pop(name) for name in apart)
        for name in scaled:
            signals[name] = float(signals[name])
        in_range = all(lo <= signals[name] <= hi for name, lo, hi in spec.limits)
        return signals, raw, in_range

    return unpack


def reference(codec: Codec) -> Codec:
    """``codec`` with every frame packed and unpacked by cantools (in place; returned)."""
    for name, spec in list(codec.frames.items()):
        plain = dataclasses.replace(spec, pack=cantools_pack(spec), unpack=cantools_unpack(spec))
        codec.frames[name] = codec.by_id[spec.frame_id] = plain
    return codec
