"""The DBC's frames as the codec uses them: ``FrameSpec`` per frame, checked at load.

``frame_spec(message)`` checks a cantools message against the codec's rules (classic 11-bit
frames, byte-aligned CRC and counter, E2E data ID and max delta, a MAC in the last bytes) and
derives the constants the hot path needs: the precompiled layout's pack and unpack (the
codec's one encode and one decode path), the generated CRC, ranges and clamps. ``macs`` builds
each frame's MAC for a SecOC key.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

from cantools.database.can import Message

from dbc import e2e, secoc
from dbc.layout import Layout

CRC_SIGNAL = "crc"
COUNTER_SIGNAL = "counter"
E2E_SIGNALS = frozenset({CRC_SIGNAL, COUNTER_SIGNAL})
MAC_SIGNAL = "mac"
CODEC_SIGNALS = E2E_SIGNALS | {MAC_SIGNAL}  # set by the codec, never by a caller
SECURED_FRAME = "VALVE_CMD"  # the frame whose MAC runs over the sender's freshness value
SYNC_FRAME = "SECOC_SYNC"  # carries that freshness value (its bits 4..) to the receivers
DATA_ID_ATTRIBUTE = "E2EDataID"
MAX_DELTA_ATTRIBUTE = "E2EMaxDeltaCounter"
MAX_CLASSIC_DLC = 8




class CodecError(Exception):
    """Base of the codec's errors."""


class DatabaseError(CodecError):
    """The DBC does not meet the codec's rules (E2E signals, data IDs, cycle times, ...)."""


class EncodeError(CodecError, ValueError):
    """Signals that cannot be encoded: unknown frame, missing, non-finite or out of range."""


@dataclass(frozen=True, slots=True)
class FrameSpec:
    """One frame of the DBC with the constants the hot path needs, computed at load."""

    name: str
    frame_id: int
    length: int
    cycle_time: float  # [s]
    senders: frozenset[str]
    receivers: frozenset[str]
    data_id: int
    max_delta: int
    message: Message
    layout: Layout  # the precompiled bit layout (its ``refusal`` words an encode error)
    pack: Callable[..., int]  # payload -> the frame's integer (Layout.compile_pack)
    unpack: Callable[..., tuple[Any, ...]]  # bytes -> (signals, raw E2E, in range)
    counter_shift: int  # the counter's bit in the frame's integer
    crc: Callable[[Any], int]  # the frame's E2E CRC, generated (e2e.frame_crc_function)
    payload: tuple[str, ...]  # the signals a caller supplies (all but crc and counter)
    crc_start: int  # CRC register after the data ID bytes
    crc_index: int  # byte holding the CRC
    mac_index: int  # first byte of the SecOC MAC (the frame's last bytes); -1: no MAC
    mac_bytes: int
    limits: tuple[tuple[str, float, float], ...]  # (signal, min, max) with cantools' tolerance
    clamps: tuple[tuple[str, float, float], ...]  # (signal, min, max) of non-enum signals
    ieee: tuple[str, ...]  # IEEE float signals, checked for finiteness


def _attribute(message: Message, name: str, *, default: bool) -> int:
    """Integer message attribute ``name``; its BA_DEF_DEF_ default only if ``default``."""
    dbc = message.dbc
    if dbc is not None and name in dbc.attributes:
        return int(dbc.attributes[name].value)
    definition = dbc.attribute_definitions.get(name) if dbc is not None and default else None
    if definition is None or definition.default_value is None:
        raise DatabaseError(f"{message.name}: no {name} attribute")
    return int(definition.default_value)


def _e2e_byte(message: Message, signal_name: str, length: int) -> int:
    """Byte index of a byte-aligned E2E signal of ``length`` bits, or DatabaseError."""
    try:
        signal = message.get_signal_by_name(signal_name)
    except KeyError:
        raise DatabaseError(f"{message.name}: no {signal_name} signal") from None
    aligned = signal.start % 8 == (0 if signal.byte_order == "little_endian" else 7)
    identity = signal.conversion.scale == 1 and signal.conversion.offset == 0
    if signal.length != length or signal.is_signed or not identity or not aligned:
        raise DatabaseError(
            f"{message.name}.{signal_name}: must be an unsigned, unscaled, byte-aligned "
            f"{length}-bit signal"
        )
    return signal.start // 8


def _mac_field(message: Message) -> tuple[int, int]:
    """(first byte, bytes) of the frame's ``mac`` signal, (-1, 0) without one."""
    try:
        signal = message.get_signal_by_name(MAC_SIGNAL)
    except KeyError:
        return -1, 0
    identity = signal.conversion.scale == 1 and signal.conversion.offset == 0
    if (signal.byte_order != "little_endian" or signal.start % 8 or signal.length % 8
            or signal.is_signed or not identity
            or signal.start + signal.length != 8 * message.length):
        raise DatabaseError(f"{message.name}.{MAC_SIGNAL}: must be an unsigned, unscaled, "
                            "little-endian, byte-aligned signal in the frame's last bytes")
    return signal.start // 8, signal.length // 8


def frame_spec(message: Message) -> FrameSpec:
    """The frame's ``FrameSpec``, or DatabaseError when it breaks the codec's rules."""
    name = message.name
    if message.is_container or message.is_multiplexed():
        raise DatabaseError(f"{name}: containers and multiplexed frames are not supported")
    if message.is_extended_frame or message.is_fd or message.length > MAX_CLASSIC_DLC:
        raise DatabaseError(f"{name}: only classic CAN frames with 11-bit IDs are supported")
    if not message.cycle_time:
        raise DatabaseError(f"{name}: no GenMsgCycleTime")
    crc_index = _e2e_byte(message, CRC_SIGNAL, 8)
    _e2e_byte(message, COUNTER_SIGNAL, 4)
    data_id = _attribute(message, DATA_ID_ATTRIBUTE, default=False)
    max_delta = _attribute(message, MAX_DELTA_ATTRIBUTE, default=True)
    if not 1 <= max_delta < e2e.COUNTER_MODULO:
        raise DatabaseError(f"{name}: {MAX_DELTA_ATTRIBUTE} must be 1..15, not {max_delta}")

    mac_index, mac_bytes = _mac_field(message)
    signals = [s for s in message.signals if s.name not in CODEC_SIGNALS]
    limits, clamps = [], []
    for s in signals:
        if s.minimum is None or s.maximum is None:
            continue
        tolerance = abs(s.conversion.scale) * 1e-6  # as cantools' own range check
        limits.append((s.name, s.minimum - tolerance, s.maximum + tolerance))
        if not s.choices:
            clamps.append((s.name, s.minimum, s.maximum))
    payload = tuple(s.name for s in signals)
    layout = Layout.of(message)
    if layout is None:
        raise DatabaseError(f"{name}: only little-endian integer and 32/64-bit IEEE float "
                            "signals are supported")
    apart = (CRC_SIGNAL, COUNTER_SIGNAL) + ((MAC_SIGNAL,) if mac_index >= 0 else ())
    pack = layout.compile_pack(payload, {n: (lo, hi) for n, lo, hi in clamps})
    unpack = layout.compile_unpack(payload, apart, limits)
    counter_shift = layout.field(COUNTER_SIGNAL)[1].shift
    crc_start = e2e.data_id_start(data_id)
    return FrameSpec(
        name=name,
        frame_id=message.frame_id,
        length=message.length,
        cycle_time=message.cycle_time / 1000.0,
        senders=frozenset(message.senders),
        receivers=frozenset(message.receivers),
        data_id=data_id,
        max_delta=max_delta,
        message=message,
        layout=layout,
        pack=pack,
        unpack=unpack,
        counter_shift=counter_shift,
        crc=e2e.frame_crc_function(crc_start, message.length, crc_index),
        payload=payload,
        crc_start=crc_start,
        crc_index=crc_index,
        mac_index=mac_index,
        mac_bytes=mac_bytes,
        limits=tuple(limits),
        clamps=tuple(clamps),
        ieee=tuple(s.name for s in signals if s.conversion.is_float),
    )


def macs(key: bytes | None, specs: Iterable[FrameSpec]) -> dict[int, secoc.Mac]:
    """Per frame ID with a ``mac`` signal, its MAC function for ``key`` (none without)."""
    if key is None:
        return {}
    return {f.frame_id: secoc.Mac(key, f.data_id, f.mac_bytes) for f in specs if f.mac_index >= 0}
