"""The one codec: SI signal values <-> ``can.Message``, with E2E protection, from the DBC.

Nothing else in the project builds or parses frame bytes. The DBC (``rac_bench.dbc``) is the
truth: it is loaded with ``strict=True`` and each frame's constants derived from it
(``dbc.frames``), once per process and file (``Codec.load`` parses a file again only when its
size or modification time changed). This module: ``Codec``, the frames and the sending side;
the receiving side is ``dbc.receiver``; bus load and the tables of docs/can.md ``dbc.busload``.

Sending (``Codec``, one per sending node: it owns the per-frame alive counters):

1. the payload packed by the frame's precompiled ``dbc.layout.Layout`` (cantools' own rules,
   without its generic machinery; the only encode path): the generated ``pack`` (payload
   only, with the finiteness, saturation and range checks), the counter OR-ed in; values it
   refuses raise ``EncodeError`` with the layout's ``refusal`` (which signal, and why);
2. CRC-8 SAE J1850 over the frame's data ID and the encoded bytes except the CRC byte (one
   generated expression per frame, ``e2e.frame_crc_function``), written into the CRC byte.

SecOC (``dbc/secoc.py``, docs/can.md "Source authentication"): a codec loaded with a key puts
a truncated MAC into every frame with a ``mac`` signal, before the CRC. ``VALVE_CMD``'s MAC runs
over its 64-bit freshness value FV (a per-codec message counter from ``secoc.initial_fv``,
whose low 4 bits are the alive counter); ``SECOC_SYNC`` tells receivers where FV stands. A
receiver with the key rebuilds FV from the counter and checks the MAC (``AUTH_ERROR``); without
a key the ``mac`` signal is ignored and the frame is handled as before.

Physical values in the DBC are SI (m, Pa, V, s), so there is no unit conversion: scaled
signals decode to ``float``, enumerations, flags and counts to ``int``; values are numbers
(enumeration members, not choice names). cantools is the reference the tests hold the
layouts to (``tests/dbc/test_layout.py``, ``tests/support/reference_codec.py``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from functools import lru_cache
from pathlib import Path
from typing import Any

import can
import cantools
from cantools.database.can import Database

import dbc
from dbc import e2e, secoc
from dbc.enums import SensorStatus, ValveMode
from dbc.frames import (
    CODEC_SIGNALS,
    MAC_SIGNAL,
    SECURED_FRAME,
    SYNC_FRAME,
    DatabaseError,
    EncodeError,
    FrameSpec,
    frame_spec,
    macs,
)
from dbc.receiver import Receiver

# beside the package's __init__, not this file: compiled (rac_native), this module is elsewhere
DEFAULT_DBC = Path(dbc.__file__).with_name("rac_bench.dbc")


class Codec:
    """The database's frames, and the sender side: per-frame alive counters, encode.

    ``secoc_key`` (16..32 bytes) turns SecOC on: MACs in the frames that have a ``mac``
    signal, and ``VALVE_CMD``'s freshness value starting at ``fv`` (default
    ``secoc.initial_fv()``, from the wall clock). Receivers of this codec check them.
    """

    def __init__(self, database: Database, secoc_key: bytes | None = None,
                 fv: int | None = None, *, specs: Sequence[FrameSpec] | None = None) -> None:
        """``specs``: ``database``'s frames already checked (``load``), else built here."""
        if specs is None:
            specs = [frame_spec(m) for m in database.messages]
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
        self._macs = macs(self._key, specs)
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
        """Load the packaged DBC (or ``path``) strictly; ``secoc_key``, ``fv``: as ``Codec``.

        The parsed file and its checked frames are shared by the codecs of one process (they
        are read only); each codec has its own counters, freshness and MACs."""
        file = Path(path or DEFAULT_DBC).resolve()
        stat = file.stat()
        db, specs = _parsed(str(file), stat.st_mtime_ns, stat.st_size)
        return cls(db, secoc_key, fv, specs=specs)

    @property
    def secured(self) -> bool:
        """True when this codec has a SecOC key (MACs are computed and checked)."""
        return self._key is not None

    @property
    def secoc_key(self) -> bytes | None:
        """The SecOC key (None: off), for the frames signed beside the codec
        (``dbc.feedback_auth``, ``dbc.param_auth``)."""
        return self._key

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
        return self._encode(spec, signals, True, saturate)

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
        values = {"enable": bool(enable), "valve_mode": mode, "command": u,
                  "fb_counter": fb_counter}
        return self._encode(self.frame("VALVE_CMD"), values, False, False)  # checked above

    def encode_secoc_sync(self) -> can.Message:
        """``SECOC_SYNC`` with where ``VALVE_CMD``'s freshness value stands (needs a key);
        send it just before the next ``VALVE_CMD``."""
        if self._key is None:
            raise EncodeError(f"{SYNC_FRAME}: SecOC is off (no key)")
        fv_high = self._fv >> secoc.COUNTER_BITS
        return self._encode(self.by_id[self._sync_id], {"sync_fv_high": fv_high}, True, False)

    def encode_valve_fv(self, fv: int) -> can.Message:
        """``VALVE_FV``: the valve announces ``fv``, the last freshness value it accepted
        (needs a key; 0: none)."""
        if self._key is None:
            raise EncodeError("VALVE_FV: SecOC is off (no key)")
        return self._encode(self.frames["VALVE_FV"], {"valve_fv_high": fv >> secoc.COUNTER_BITS},
                            True, False)

    def start_above(self, fv_high: int) -> bool:
        """Move this sender's freshness past a valve's ``VALVE_FV.valve_fv_high``, to the first
        value a sync can announce above anything the valve accepted; True if it moved
        (then a ``SECOC_SYNC`` must go out before the next ``VALVE_CMD``)."""
        start = (fv_high + 1) << secoc.COUNTER_BITS
        if self._key is None or self._fv >= start or start >= 1 << 64:
            return False
        self._fv = start
        self._tx_counter[self._secured_id] = start & secoc.COUNTER_MASK
        return True

    def encode_position(self, y: float, status: int = SensorStatus.OK) -> can.Message:
        """``POS_FB`` with position ``y`` [m], unsigned (``pos_tag`` 0: SecOC off; a sensor with
        the key signs it, ``dbc.feedback_auth``)."""
        return self.encode("POS_FB", {"pos_status": status, "position": y, "pos_tag": 0})

    def encode_pressures(
        self, p1: float, p2: float, ps: float, status: int = SensorStatus.OK
    ) -> can.Message:
        """``PRES_FB`` with chamber and supply pressures [Pa]."""
        return self.encode("PRES_FB", {"pres_status": status, "p1": p1, "p2": p2, "ps": ps})

    def _encode(self, spec: FrameSpec, values: Mapping[str, Any], check: bool,
                saturate: bool) -> can.Message:
        """The one encode path: ``spec.pack`` (``check``: ranges and exact signal set;
        ``saturate``: clamps first), the counter OR-ed in, then MAC and CRC; a refusal
        raises ``EncodeError`` saying which signal and why (the counter stays)."""
        try:
            word = spec.pack(values, check, saturate)
        except (KeyError, TypeError, ValueError, OverflowError):
            raise EncodeError(_refusal(spec, values, check, saturate)) from None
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
            else:  # a sync-like frame: over the FV its one payload signal announces (bits 4..)
                announced = spec.unpack(data)[0][spec.payload[0]]
                fv = int(announced) << secoc.COUNTER_BITS
            tag = self._macs[spec.frame_id](fv, data[1:mac_index])
            data[mac_index:] = tag.to_bytes(spec.mac_bytes, "little")
        data[spec.crc_index] = spec.crc(data)
        self._tx_counter[spec.frame_id] = (counter + 1) % e2e.COUNTER_MODULO
        return can.Message(
            arbitration_id=spec.frame_id, is_extended_id=False, dlc=spec.length, data=data
        )


_VALVE_MODES = frozenset(int(m) for m in ValveMode)


@lru_cache(maxsize=4)
def _parsed(path: str, mtime_ns: int, size: int) -> tuple[Database, tuple[FrameSpec, ...]]:
    """The DBC at ``path`` parsed strictly and its frames checked (``frame_spec``), cached by
    the file's path, modification time and size."""
    db = cantools.database.load_file(path, database_format="dbc", strict=True)
    if not isinstance(db, Database):
        raise DatabaseError(f"{path}: not a CAN database")
    return db, tuple(frame_spec(m) for m in db.messages)


def _refusal(spec: FrameSpec, values: Mapping[str, Any], check: bool, saturate: bool) -> str:
    """Why ``spec.pack`` refused ``values``, in words (the error path, not a second encoder)."""
    if not CODEC_SIGNALS.isdisjoint(values):
        return f"{spec.name}: crc, counter and mac are set by the codec"
    values = dict(values)
    if saturate:  # what pack checks comes after its clamp
        for key, lo, hi in spec.clamps:
            value = values.get(key)
            if isinstance(value, int | float) and math.isfinite(value):
                values[key] = min(max(value, lo), hi)
    return spec.layout.refusal(values, spec.payload, check)
