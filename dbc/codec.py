"""The one codec: SI signal values <-> ``can.Message``, with E2E protection, from the DBC.

Nothing else in the project builds or parses frame bytes. The DBC (``rac_bench.dbc``) is the
truth: it is loaded once with ``strict=True``, each frame's cantools message (whose codec
cantools builds at load) is looked up once, and the per-frame E2E constants are derived from it.

Sending (``Codec``, one per sending node: it owns the per-frame alive counters):

1. the payload packed by the frame's precompiled ``dbc.layout.Layout`` (cantools' own rules,
   without its generic machinery): the fused ``pack`` (payload only, with the finiteness,
   saturation and range checks), the counter OR-ed in; anything it does not take goes the
   checked way, ``signals + counter + crc=0`` through the layout's ``encode`` or, for frames a
   layout does not cover and choice names, ``message.encode(..., strict=True)``, which words
   the error;
2. CRC-8 SAE J1850 over the frame's data ID and the encoded bytes except the CRC byte (one
   generated expression per frame, ``e2e.frame_crc_function``), written into the CRC byte.

SecOC (``dbc/secoc.py``, docs/can.md "Source authentication"): a codec loaded with a key puts
a truncated MAC into every frame with a ``mac`` signal, before the CRC. ``VALVE_CMD``'s MAC runs
over its 64-bit freshness value FV (a per-codec message counter from ``secoc.initial_fv``,
whose low 4 bits are the alive counter); ``SECOC_SYNC`` tells receivers where FV stands. A
receiver with the key rebuilds FV from the counter and checks the MAC (``AUTH_ERROR``); without
a key the ``mac`` signal is ignored and the frame is handled as before.

Receiving (``Receiver``, one per receiving node: it keeps the last counter per frame ID) never
raises; it returns ``Decoded(name, status, counter, signals, frame_id)`` with a ``Status``.
Physical values in the DBC are SI (m, Pa, V, s), so there is no unit conversion here: scaled
signals decode to ``float``, enumerations, flags and counts to ``int``.

``python -m dbc.codec`` prints the frame, signal and bus-load tables that ``docs/can.md`` embeds.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import can
import cantools
from cantools.database.can import Database, Message
from cantools.database.errors import DecodeError as _CantoolsDecodeError
from cantools.database.errors import Error as _CantoolsError

import dbc
from dbc import e2e, secoc
from dbc.layout import Layout, LayoutError

# beside the package's __init__, not this file: compiled (rac_native), this module is elsewhere
DEFAULT_DBC = Path(dbc.__file__).with_name("rac_bench.dbc")
CRC_SIGNAL = "crc"
COUNTER_SIGNAL = "counter"
E2E_SIGNALS = frozenset({CRC_SIGNAL, COUNTER_SIGNAL})
MAC_SIGNAL = "mac"
CODEC_SIGNALS = E2E_SIGNALS | {MAC_SIGNAL}  # set by the codec, never by a caller
SECURED_FRAME = "VALVE_CMD"  # the frame whose MAC runs over the sender's freshness value
SYNC_FRAME = "SECOC_SYNC"  # carries that freshness value (its bits 4..) to the receivers
DATA_ID_ATTRIBUTE = "E2EDataID"
MAX_DELTA_ATTRIBUTE = "E2EMaxDeltaCounter"
DEFAULT_BITRATE = 1_000_000
MAX_CLASSIC_DLC = 8

SignalValue = float | int


class CodecError(Exception):
    """Base of the codec's errors."""


class DatabaseError(CodecError):
    """The DBC does not meet the codec's rules (E2E signals, data IDs, cycle times, ...)."""


class EncodeError(CodecError, ValueError):
    """Signals that cannot be encoded: unknown frame, missing, non-finite or out of range."""


class Status(enum.IntEnum):
    """Outcome of ``Receiver.decode``; only ``OK`` means "use it"."""

    OK = 0
    CRC_ERROR = 1
    COUNTER_REPEAT = 2
    COUNTER_JUMP = 3
    WRONG_LENGTH = 4
    UNKNOWN_ID = 5
    OUT_OF_RANGE = 6
    NOT_FINITE = 7
    AUTH_ERROR = 8  # SecOC: the MAC does not verify with the rebuilt freshness value
    NO_FRESHNESS = 9  # SecOC: no freshness value yet (no SECOC_SYNC adopted)


class ControllerState(enum.IntEnum):
    """``CTRL_STATUS.state`` (VAL_ table)."""

    INIT = 0
    READY = 1
    ARMED = 2
    RUNNING = 3
    STOPPING = 4
    SAFE = 5
    FAULT = 6


class FaultCode(enum.IntEnum):
    """``CTRL_STATUS.fault_code`` (VAL_ table)."""

    NONE = 0
    RX_TIMEOUT = 1
    E2E_ERROR = 2
    OVERRUN = 3
    POSITION_LIMIT = 4
    PRESSURE_LIMIT = 5
    SENSOR_FAULT = 6
    NOT_FINITE = 7
    OPERATOR_STOP = 8
    INTERNAL = 9
    SUPPLY_LOW = 10
    RX_JITTER = 11
    LOG_WRITE = 12  # the run's log could not be written (disk full)


class ValveMode(enum.IntEnum):
    """``VALVE_CMD.mode`` (VAL_ table)."""

    NORMAL = 0
    HOLD = 1
    FAILSAFE = 2


class SensorStatus(enum.IntEnum):
    """``status`` of ``POS_FB``, ``PRES_FB`` and ``PRES_TANK_FB`` (VAL_ tables)."""

    OK = 0
    NOT_READY = 1
    OUT_OF_RANGE = 2
    FAULT = 3


class SimMode(enum.IntEnum):
    """``SIM_STATUS.mode`` (VAL_ table)."""

    STOPPED = 0
    RUNNING = 1
    PAUSED = 2
    FAULT = 3


class PlantModel(enum.IntEnum):
    """``SIM_STATUS.plant_model`` (VAL_ table)."""

    CONTROL_MODEL = 0
    FULL_MODEL = 1


class OperatorRequest(enum.IntEnum):
    """``OPERATOR_CMD.request`` (VAL_ table)."""

    NONE = 0
    ARM = 1
    STOP = 2
    RESET = 3


#: Which enum mirrors which DBC VAL_ table (the tests hold them equal).
ENUM_SIGNALS: tuple[tuple[str, str, type[enum.IntEnum]], ...] = (
    ("CTRL_STATUS", "state", ControllerState),
    ("CTRL_STATUS", "fault_code", FaultCode),
    ("VALVE_CMD", "mode", ValveMode),
    ("POS_FB", "status", SensorStatus),
    ("PRES_FB", "status", SensorStatus),
    ("PRES_TANK_FB", "status", SensorStatus),
    ("SIM_STATUS", "mode", SimMode),
    ("SIM_STATUS", "plant_model", PlantModel),
    ("OPERATOR_CMD", "request", OperatorRequest),
)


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
    layout: Layout | None  # the precompiled fast path; None: cantools' generic codec
    pack: Callable[..., int] | None  # payload -> the frame's integer (Layout.compile_pack)
    unpack: Callable[..., tuple[Any, ...]] | None  # bytes -> (signals, raw E2E, in range)
    counter_shift: int  # the counter's bit in the frame's integer (frames with a layout)
    crc: Callable[[Any], int]  # e2e.frame_crc of this frame, generated (frame_crc_function)
    payload: tuple[str, ...]  # the signals a caller supplies (all but crc and counter)
    crc_start: int  # CRC register after the data ID bytes
    crc_index: int  # byte holding the CRC
    mac_index: int  # first byte of the SecOC MAC (the frame's last bytes); -1: no MAC
    mac_bytes: int
    limits: tuple[tuple[str, float, float], ...]  # (signal, min, max) with cantools' tolerance
    clamps: tuple[tuple[str, float, float], ...]  # (signal, min, max) of non-enum signals
    to_float: tuple[str, ...]  # scaled integer signals, decoded as float
    ieee: tuple[str, ...]  # IEEE float signals, checked for finiteness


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


def _frame_spec(message: Message) -> FrameSpec:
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
    pack = unpack = None
    counter_shift = -1
    if layout is not None:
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
        to_float=tuple(
            s.name
            for s in signals
            if not s.conversion.is_float and (s.conversion.scale != 1 or s.conversion.offset != 0)
        ),
        ieee=tuple(s.name for s in signals if s.conversion.is_float),
    )


def _macs(key: bytes | None, specs: Iterable[FrameSpec]) -> dict[int, secoc.Mac]:
    """Per frame ID with a ``mac`` signal, its MAC function for ``key`` (none without)."""
    if key is None:
        return {}
    return {f.frame_id: secoc.Mac(key, f.data_id, f.mac_bytes) for f in specs if f.mac_index >= 0}


class Codec:
    """The database's frames, and the sender side: per-frame alive counters, encode.

    ``secoc_key`` (16..32 bytes) turns SecOC on: MACs in the frames that have a ``mac``
    signal, and ``VALVE_CMD``'s freshness value starting at ``fv`` (default
    ``secoc.initial_fv()``, from the wall clock). Receivers of this codec check them.
    """

    def __init__(self, database: Database, secoc_key: bytes | None = None,
                 fv: int | None = None) -> None:
        specs = [_frame_spec(m) for m in database.messages]
        data_ids = [f.data_id for f in specs]
        if len(set(data_ids)) != len(data_ids):
            raise DatabaseError(f"E2E data IDs are not unique: {sorted(data_ids)}")
        self.database = database
        self.frames: dict[str, FrameSpec] = {f.name: f for f in specs}
        self.by_id: dict[int, FrameSpec] = {f.frame_id: f for f in specs}
        self._tx_counter: dict[int, int] = dict.fromkeys(self.by_id, 0)
        self._valve_range = (-math.inf, math.inf)
        if "VALVE_CMD" in self.frames:  # a test database may have no valve
            command = self.frames["VALVE_CMD"].message.get_signal_by_name("command")
            lo, hi = command.minimum, command.maximum
            self._valve_range = (-math.inf if lo is None else float(lo),
                                 math.inf if hi is None else float(hi))
        self._key = None if secoc_key is None else secoc.check_key(secoc_key)
        self._macs = _macs(self._key, specs)
        secured = self.frames.get(SECURED_FRAME)
        sync = self.frames.get(SYNC_FRAME)
        self._secured_id = secured.frame_id if secured is not None else -1
        self._sync_id = sync.frame_id if sync is not None else -1
        if self._key is not None and (secured is None or sync is None or secured.mac_index < 0
                                      or sync.mac_index < 0):
            raise DatabaseError(f"SecOC needs {SECURED_FRAME} and {SYNC_FRAME} with a "
                                f"{MAC_SIGNAL} signal")
        self._fv = secoc.initial_fv() if fv is None else int(fv)
        if not 0 <= self._fv < 1 << 64:
            raise EncodeError(f"freshness value {self._fv} is not a 64-bit unsigned integer")
        if self._key is not None:
            self._tx_counter[self._secured_id] = self._fv & secoc.COUNTER_MASK

    @classmethod
    def load(cls, path: str | Path | None = None, *, secoc_key: bytes | None = None,
             fv: int | None = None) -> Codec:
        """Load the packaged DBC (or ``path``) strictly; ``secoc_key``, ``fv``: as ``Codec``."""
        db = cantools.database.load_file(
            str(path or DEFAULT_DBC), database_format="dbc", strict=True
        )
        if not isinstance(db, Database):
            raise DatabaseError(f"{path or DEFAULT_DBC}: not a CAN database")
        return cls(db, secoc_key, fv)

    @property
    def secured(self) -> bool:
        """True when this codec has a SecOC key (MACs are computed and checked)."""
        return self._key is not None

    @property
    def freshness(self) -> int:
        """The freshness value the next ``VALVE_CMD`` of this codec will carry."""
        return self._fv

    def frame(self, name: str) -> FrameSpec:
        """The frame called ``name``; KeyError names the known frames."""
        try:
            return self.frames[name]
        except KeyError:
            raise KeyError(f"no frame {name!r}; known: {sorted(self.frames)}") from None

    def ids_sent_by(self, *nodes: str) -> frozenset[int]:
        """IDs that any of ``nodes`` transmits: the frames a node must ignore when echoed."""
        wanted = set(nodes)
        return frozenset(f.frame_id for f in self.by_id.values() if f.senders & wanted)

    def ids_received_by(self, *nodes: str) -> frozenset[int]:
        """IDs that any of ``nodes`` receives (signal receivers in the DBC)."""
        wanted = set(nodes)
        return frozenset(f.frame_id for f in self.by_id.values() if f.receivers & wanted)

    def next_counter(self, name: str) -> int:
        """Alive counter (0..15) the next frame ``name`` encoded by this codec will carry."""
        return self._tx_counter[self.frame(name).frame_id]

    def set_next_counter(self, name: str, counter: int) -> None:
        """Make the next frame ``name`` carry alive counter ``counter`` (fault injection);
        for the secured frame FV moves up to the next value with those low bits."""
        spec = self.frame(name)
        if not 0 <= counter < e2e.COUNTER_MODULO:
            raise EncodeError(f"{name}: counter {counter} is not 0..15")
        if self._key is not None and spec.frame_id == self._secured_id:
            self._fv = secoc.fv_at_or_after(self._fv, counter)
        self._tx_counter[spec.frame_id] = counter

    def receiver(self) -> Receiver:
        """A new receiver with its own counter history (and this codec's SecOC key)."""
        return Receiver(self.by_id, self._key, self._secured_id, self._sync_id)


    # -- sending ---------------------------------------------------------------------------

    def encode(
        self, name: str, signals: Mapping[str, Any], *, saturate: bool = False
    ) -> can.Message:
        """Encode ``signals`` (SI, every payload signal, no crc/counter) as frame ``name``.

        Raises ``EncodeError`` on an unknown frame, a missing, extra or non-finite signal,
        or an out-of-range value, unless ``saturate``: that clamps every signal but the
        enumerations to its DBC range (telemetry, saturating counts).
        """
        spec = self.frames.get(name)
        if spec is None:
            raise EncodeError(f"no frame {name!r}; known: {sorted(self.frames)}")
        msg = self._fused(spec, signals, True, saturate)
        if msg is not None:
            return msg
        # the checks below word the error (or cantools encodes a choice name)
        if not CODEC_SIGNALS.isdisjoint(signals):
            raise EncodeError(f"{name}: crc, counter and mac are set by the codec")
        values = dict(signals)
        for key, value in values.items():
            if isinstance(value, float) and not math.isfinite(value):
                raise EncodeError(f"{name}.{key} is not finite: {value}")
        if saturate:
            for key, lo, hi in spec.clamps:
                value = values.get(key)
                if isinstance(value, int | float):
                    values[key] = min(max(value, lo), hi)
        return self._pack(spec, values)

    def encode_valve_command(
        self, u: float, enable: bool = True, mode: int = ValveMode.NORMAL, fb_counter: int = 0
    ) -> can.Message:
        """``VALVE_CMD`` with command ``u`` [V], saturated to the DBC's range; NaN raises.

        ``fb_counter`` is the alive counter (0..15) of the ``POS_FB`` frame the command was
        computed from (``Decoded.counter``); the lockstep simulator steps only on a match.
        """
        if u != u:
            raise EncodeError("VALVE_CMD.command is not finite: nan")
        lo, hi = self._valve_range
        u = lo if u < lo else hi if u > hi else u
        if not 0 <= fb_counter < e2e.COUNTER_MODULO or mode not in _VALVE_MODES:
            raise EncodeError(f"VALVE_CMD: fb_counter {fb_counter} or mode {mode} out of range")
        values = {"enable": bool(enable), "mode": mode, "command": u, "fb_counter": fb_counter}
        spec = self.frame("VALVE_CMD")
        msg = self._fused(spec, values, False, False)  # every value is checked above
        return msg if msg is not None else self._pack(spec, values, strict=False)

    def encode_secoc_sync(self) -> can.Message:
        """``SECOC_SYNC`` with where ``VALVE_CMD``'s freshness value stands (needs a key);
        send it just before the next ``VALVE_CMD``."""
        if self._key is None:
            raise EncodeError(f"{SYNC_FRAME}: SecOC is off (no key)")
        fv_high = self._fv >> secoc.COUNTER_BITS
        spec = self.by_id[self._sync_id]
        return self._pack(spec, {"fv_high": fv_high})

    def encode_position(self, y: float, status: int = SensorStatus.OK) -> can.Message:
        """``POS_FB`` with position ``y`` [m]."""
        return self.encode("POS_FB", {"status": status, "position": y})

    def encode_pressures(
        self, p1: float, p2: float, ps: float, status: int = SensorStatus.OK
    ) -> can.Message:
        """``PRES_FB`` with chamber and supply pressures [Pa]."""
        return self.encode("PRES_FB", {"status": status, "p1": p1, "p2": p2, "ps": ps})

    def _pack(self, spec: FrameSpec, values: dict[str, Any], strict: bool = True) -> can.Message:
        """The slow path: every signal through the layout's checked encode, or cantools."""
        counter = self._tx_counter[spec.frame_id]
        values[COUNTER_SIGNAL] = counter
        values[CRC_SIGNAL] = 0
        if spec.mac_index >= 0:
            values[MAC_SIGNAL] = 0
        data = None
        if spec.layout is not None:
            try:
                data = spec.layout.encode(values, check=strict)
            except LayoutError:
                data = None  # cantools decides below, and words the error
        if data is None:  # no layout for this frame, or a value it does not take (a choice name)
            try:
                data = spec.message.encode(values, scaling=True, padding=False, strict=strict)
            except (_CantoolsError, KeyError, TypeError, ValueError, AttributeError,
                    OverflowError) as exc:  # OverflowError: a huge value in round()
                raise EncodeError(f"{spec.name}: {exc}") from exc
        return self._frame(spec, bytearray(data), counter)

    def _fused(self, spec: FrameSpec, values: Mapping[str, Any], check: bool,
               saturate: bool) -> can.Message | None:
        """The fast path (``spec.pack``, the counter OR-ed in); None when the frame has no
        layout or ``pack`` refuses the values: then the slow path decides and words why."""
        if spec.pack is None:
            return None
        try:
            word = spec.pack(values, check, saturate)
        except (KeyError, TypeError, ValueError, OverflowError):
            return None
        counter = self._tx_counter[spec.frame_id]
        data = bytearray((word | counter << spec.counter_shift).to_bytes(spec.length, "little"))
        return self._frame(spec, data, counter)

    def _frame(self, spec: FrameSpec, data: bytearray, counter: int) -> can.Message:
        """``data`` (counter in, crc and mac 0) with its MAC and CRC, as the next frame."""
        mac_index = spec.mac_index
        key = self._key
        if mac_index >= 0 and key is not None:
            if spec.frame_id == self._secured_id:
                fv = self._fv
                self._fv = fv + 1
            else:  # the sync: over the freshness value it announces, as encoded (saturated)
                announced = _cantools_decode(spec.message, bytes(data))["fv_high"]
                fv = int(announced) << secoc.COUNTER_BITS
            tag = self._macs[spec.frame_id](fv, data[1:mac_index])
            data[mac_index:] = tag.to_bytes(spec.mac_bytes, "little")
        data[spec.crc_index] = spec.crc(data)
        self._tx_counter[spec.frame_id] = (counter + 1) % e2e.COUNTER_MODULO
        return can.Message(
            arbitration_id=spec.frame_id, is_extended_id=False, dlc=spec.length, data=data
        )


_VALVE_MODES = frozenset(int(m) for m in ValveMode)


def _cantools_decode(message: Message, data: bytes) -> dict[str, Any]:
    """cantools' checked decode of a frame without choices: signal name to raw or SI value."""
    out = message.decode(data, decode_choices=False, scaling=True, allow_excess=False)
    assert isinstance(out, dict)  # a plain frame (not a container) decodes to a dict
    return out


_new_tuple = tuple.__new__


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
        self._macs = _macs(secoc_key, frames.values())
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
        unpack = spec.unpack
        if unpack is not None:  # the fused path: signals, raw E2E signals, range in one call
            signals, raw, in_range = unpack(data)
            if raw[0] != spec.crc(data):
                return Decoded(name, Status.CRC_ERROR, -1, {}, frame_id)
            counter = raw[1]
            tag = raw[2] if spec.mac_index >= 0 else 0
        else:
            data = bytes(data)
            try:
                signals = _cantools_decode(spec.message, data)
            except (_CantoolsDecodeError, ValueError):  # only on a length let by above
                return Decoded(name, Status.WRONG_LENGTH, -1, {}, frame_id)
            if signals.pop(CRC_SIGNAL) != spec.crc(data):
                return Decoded(name, Status.CRC_ERROR, -1, {}, frame_id)
            counter = int(signals.pop(COUNTER_SIGNAL))
            tag = signals.pop(MAC_SIGNAL) if spec.mac_index >= 0 else 0
            for key in spec.to_float:
                signals[key] = float(signals[key])
            in_range = all(lo <= signals[key] <= hi for key, lo, hi in spec.limits)

        status = Status.OK
        if spec.mac_index >= 0:
            if frame_id == self._secured_id:
                status = self._fresh(spec, data, counter, tag)  # type: ignore[arg-type]
            elif self._key is not None and frame_id == self._sync_id:
                fv = signals["fv_high"] << secoc.COUNTER_BITS  # type: ignore[operator]
                if self._macs[frame_id](fv, data[1:spec.mac_index]) != tag:
                    status = Status.AUTH_ERROR
        last = self._last.get(frame_id)
        # with a key, a frame with a MAC has its freshness checked instead (secured frame:
        # above; sync: by adopt); after a failed MAC there is nothing to check
        by_counter = status is Status.OK and not (spec.mac_index >= 0 and self._key is not None)
        if by_counter and last is not None:
            delta = e2e.counter_delta(counter, last)
            if delta == 0:
                status = Status.COUNTER_REPEAT
            elif delta > spec.max_delta:
                status = Status.COUNTER_JUMP  # resynchronise on it, as E2E Profile 1 does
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


# -- bus load and the tables of docs/can.md -------------------------------------------------


def frame_bits(dlc: int, extended: bool = False) -> int:
    """Worst-case bits of one classic CAN data frame, stuffing and 3-bit interframe space in.

    Stuffing applies from SOF to the end of the CRC field (34 + 8*dlc bits for an 11-bit ID,
    54 + 8*dlc for 29-bit), at most one stuff bit per 4 bits after the first; then 13 fixed
    bits: CRC delimiter, ACK slot and delimiter, 7 EOF, 3 IFS. ``frame_bits(8) == 135``.
    """
    stuffed = (54 if extended else 34) + 8 * dlc
    return stuffed + 13 + (stuffed - 1) // 4


class LoadRow(NamedTuple):
    """One frame's share of the bus."""

    name: str
    frame_id: int
    dlc: int
    period: float  # [s]
    bits: int  # worst case per frame
    load: float  # fraction of the bit rate


class BusLoad(NamedTuple):
    """Worst-case bus load of every cyclic frame at its GenMsgCycleTime."""

    bitrate: int
    rows: tuple[LoadRow, ...]
    total: float  # fraction of the bit rate


def bus_load(database: Database, bitrate: int | None = None) -> BusLoad:
    """Worst-case load from the DBC's cycle times; ``bitrate`` defaults to its Baudrate."""
    if bitrate is None:
        bus_rates = [b.baudrate for b in database.buses if b.baudrate]
        bitrate = bus_rates[0] if bus_rates else DEFAULT_BITRATE
    rows = []
    for m in sorted(database.messages, key=lambda m: m.frame_id):
        if not m.cycle_time:
            raise DatabaseError(f"{m.name}: no GenMsgCycleTime")
        bits = frame_bits(m.length, m.is_extended_frame)
        period = m.cycle_time / 1000.0
        rows.append(LoadRow(m.name, m.frame_id, m.length, period, bits, bits / period / bitrate))
    return BusLoad(bitrate, tuple(rows), sum(r.load for r in rows))


def _names(nodes: Iterable[str]) -> str:
    return ", ".join(sorted(nodes))


def _signal_type(signal: Any) -> str:
    if signal.conversion.is_float:
        return f"float{signal.length}"
    return f"{'s' if signal.is_signed else 'u'}{signal.length}"


def markdown_tables(codec: Codec) -> str:
    """Frame, signal and bus-load tables (Markdown), as embedded in ``docs/can.md``."""
    database = codec.database
    messages = sorted(database.messages, key=lambda m: m.frame_id)
    lines = [
        "| ID | Frame | DLC | Period | E2E data ID | Max counter delta | Senders | Receivers |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for m in messages:
        spec = codec.by_id[m.frame_id]
        lines.append(
            f"| 0x{m.frame_id:03X} | {m.name} | {m.length} | {m.cycle_time} ms "
            f"| 0x{spec.data_id:04X} | {spec.max_delta} | {_names(m.senders)} "
            f"| {_names(m.receivers)} |"
        )
    lines += [
        "",
        "| Frame | Signal | Start bit | Type | Scale | Offset | Min | Max | Unit | Meaning |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for m in messages:
        for s in m.signals:
            if s.name in E2E_SIGNALS:
                continue
            c = s.conversion
            meaning = s.comment or ""
            if s.choices:
                meaning += " " + ", ".join(f"{int(k)} {v}" for k, v in s.choices.items())
            lines.append(
                f"| {m.name} | {s.name} | {s.start} | {_signal_type(s)} | {c.scale:.10g} "
                f"| {c.offset:.10g} | {s.minimum:.10g} | {s.maximum:.10g} | {s.unit or ''} "
                f"| {meaning.strip()} |"
            )
    load = bus_load(database)
    lines += [
        "",
        f"| ID | Frame | DLC | Period | Worst-case bits | Load at {load.bitrate / 1e6:g} Mbit/s |",
        "|---|---|---|---|---|---|",
    ]
    for r in load.rows:
        lines.append(
            f"| 0x{r.frame_id:03X} | {r.name} | {r.dlc} | {r.period * 1e3:g} ms | {r.bits} "
            f"| {100 * r.load:.2f} % |"
        )
    lines.append(f"| | **total** | | | | **{100 * load.total:.2f} %** |")
    return "\n".join(lines) + "\n"


def main() -> None:
    """Print the tables of ``docs/can.md`` for the packaged DBC."""
    print(markdown_tables(Codec.load()), end="")


if __name__ == "__main__":
    main()
