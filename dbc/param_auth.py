"""Parameter changes on the bus: PARAM_SYNC / PARAM_SET from an operator, their SecOC tag.

An operator session (``rac ctl set``, the panel) is one freshness stream: its first FV comes
from the wall clock (``secoc.initial_fv``, rounded up to a multiple of 16 so that the first
PARAM_SET's alive counter 0 is its low bits), PARAM_SYNC announces it (``param_fv_high``), and
each PARAM_SET carries a 16-bit tag (``set_tag``; PARAM_SYNC's ``sync_tag``): keyed BLAKE2s
(``secoc.Mac``) over the frame's E2E data ID, its 64-bit FV and bytes 1..5, as ``SECOC_SYNC``'s
MAC is. The controller
(:class:`ParamVerifier`) adopts a verified sync only above the last FV it authenticated, so a
recorded session replayed later is refused; within a session a PARAM_SET's FV is rebuilt from
its alive counter (1..15 ahead of the last). The tag fields are not called ``mac``, so the
codec's VALVE_CMD SecOC machinery leaves these frames alone; the tag is set by encoding
the frame twice through the codec (never by packing bytes here).

Values travel as ``mantissa * 10**exponent`` (28-bit mantissa: 8 significant digits).
"""

from __future__ import annotations

import math

import can

from dbc import secoc
from dbc.codec import Codec
from dbc.enums import ParamResult
from dbc.receiver import Decoded

SYNC, SET, ACK = "PARAM_SYNC", "PARAM_SET", "PARAM_ACK"
TAG_SIGNAL = {"PARAM_SYNC": "sync_tag", "PARAM_SET": "set_tag"}  # names unique in the DBC
AUTH_BYTES = 2
MANTISSA_MAX = (1 << 27) - 1
EXP_MIN, EXP_MAX = -8, 7


def split_value(value: float) -> tuple[int, int]:
    """(mantissa, exponent) with ``mantissa * 10**exponent`` closest to ``value``, the finest
    exponent whose mantissa fits; ValueError when not finite or too large."""
    if not math.isfinite(value):
        raise ValueError(f"parameter value {value} is not finite")
    for exp in range(EXP_MIN, EXP_MAX + 1):
        m = round(value / 10.0**exp)
        if abs(m) <= MANTISSA_MAX:
            return int(m), exp
    raise ValueError(f"parameter value {value:g} is too large for PARAM_SET")


def join_value(mantissa: int, exponent: int) -> float:
    return float(f"{mantissa}e{exponent}")  # correctly rounded: 18000000e-5 is 180.0


class ParamSigner:
    """The operator's side: one session's PARAM_SYNC and PARAM_SETs (own codec: own counters)."""

    def __init__(self, key: bytes, now_s: float | None = None) -> None:
        self.codec = Codec.load()  # no VALVE_CMD key: the tag is ours
        self._mac_sync = secoc.Mac(key, self.codec.frame(SYNC).data_id, AUTH_BYTES)
        self._mac_set = secoc.Mac(key, self.codec.frame(SET).data_id, AUTH_BYTES)
        self.fv = ((secoc.initial_fv(now_s) >> secoc.COUNTER_BITS) + 1) << secoc.COUNTER_BITS
        self.codec.set_next_counter(SET, 0)

    def sync(self) -> can.Message:
        return self._signed(SYNC, {"param_fv_high": self.fv >> secoc.COUNTER_BITS},
                            self.fv, self._mac_sync)

    def set(self, index: int, value: float) -> can.Message:
        """PARAM_SET of parameter ``index`` to ``value``; the next FV after it."""
        mantissa, exponent = split_value(value)
        fv = self.fv
        self.fv += 1
        return self._signed(SET, {"set_param": index, "set_mantissa": mantissa,
                                  "set_exponent": exponent}, fv, self._mac_set)

    def _signed(self, name: str, signals: dict, fv: int, mac: secoc.Mac) -> can.Message:
        counter = self.codec.next_counter(name)
        first = self.codec.encode(name, {**signals, TAG_SIGNAL[name]: 0})
        tag = mac(fv, bytes(first.data[1:_auth_index(self.codec, name)]))
        self.codec.set_next_counter(name, counter)  # the same frame again, now with its tag
        return self.codec.encode(name, {**signals, TAG_SIGNAL[name]: tag})


def _auth_index(codec: Codec, name: str) -> int:
    sig = codec.frame(name).message.get_signal_by_name(TAG_SIGNAL[name])
    return sig.start // 8


class ParamVerifier:
    """The controller's side: which PARAM_SYNC to adopt, which PARAM_SET is authentic.

    ``check(r, data)`` with a decoded frame (CRC passed) and its bytes returns, for a
    PARAM_SET, ``(ParamResult, index, value)``: ACCEPTED when its tag verifies at the FV
    rebuilt from its counter, AUTH_ERROR when not, NO_FRESHNESS before any adopted sync;
    for a PARAM_SYNC None (adopted or not: ``syncs_adopted``, ``syncs_refused``).
    """

    def __init__(self, key: bytes | None, codec: Codec) -> None:
        self.key = key
        self.codec = codec
        if key is not None:
            self._mac_sync = secoc.Mac(key, codec.frame(SYNC).data_id, AUTH_BYTES)
            self._mac_set = secoc.Mac(key, codec.frame(SET).data_id, AUTH_BYTES)
        self._i_sync = _auth_index(codec, SYNC)
        self._i_set = _auth_index(codec, SET)
        self.last_fv = -1  # the last authenticated FV (sync or set)
        self._base: int | None = None  # adopted sync: the next PARAM_SET's FV is >= this
        self.syncs_adopted = self.syncs_refused = self.auth_errors = 0

    def check(self, r: Decoded, data: bytes | bytearray
              ) -> tuple[ParamResult, int, float] | None:
        s = r.signals
        if r.name == SYNC:
            if self.key is None:
                return None
            fv = int(s["param_fv_high"]) << secoc.COUNTER_BITS
            if self._mac_sync(fv, bytes(data[1:self._i_sync])) != s["sync_tag"]:
                self.auth_errors += 1
            elif fv > self.last_fv:
                self._base, self.last_fv = fv, fv - 1
                self.syncs_adopted += 1
            else:
                self.syncs_refused += 1
            return None
        index = int(s["set_param"])
        value = join_value(int(s["set_mantissa"]), int(s["set_exponent"]))
        if self.key is None or self.last_fv < 0:
            return ParamResult.NO_FRESHNESS, index, value
        if self._base is not None:
            fv = secoc.fv_at_or_after(self._base, r.counter)
        else:
            fv = secoc.next_fv(self.last_fv, r.counter)
        if self._mac_set(fv, bytes(data[1:self._i_set])) != s["set_tag"]:
            self.auth_errors += 1
            return ParamResult.AUTH_ERROR, index, value
        self.last_fv, self._base = fv, None
        return ParamResult.ACCEPTED, index, value


def encode_ack(codec: Codec, index: int, result: ParamResult, value: float) -> can.Message:
    """PARAM_ACK: the outcome of a request and the parameter's target value after it."""
    mantissa, exponent = split_value(value if math.isfinite(value) else 0.0)
    return codec.encode(ACK, {"ack_param": index, "ack_result": int(result),
                              "ack_mantissa": mantissa, "ack_exponent": exponent})


def decode_ack(r: Decoded) -> tuple[int, ParamResult, float]:
    """(index, result, value) of a decoded PARAM_ACK."""
    s = r.signals
    return (int(s["ack_param"]), ParamResult(int(s["ack_result"])),
            join_value(int(s["ack_mantissa"]), int(s["ack_exponent"])))
