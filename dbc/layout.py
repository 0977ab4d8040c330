"""Precompiled bit layouts of the DBC's frames: the codec's fast encode and decode.

cantools' generic path (signal dicts through ``bitstruct``, choices, multiplexers, padding
masks) is too slow for the 1 kHz path (docs/can.md). A classic frame whose signals
are all little-endian integers or IEEE floats (every frame of ``rac_bench.dbc``: integers) is one
integer of at most 64 bits, so ``Layout`` keeps, per signal, what cantools derived from the DBC
at load (start bit, length, sign, scale, offset, range) and packs or unpacks with shifts and
masks.

The DBC stays the truth: a layout is built only from the cantools ``Message``, reproduces its
rounding and range rules (``tests/dbc/test_layout.py`` holds both byte-identical over random
values), and ``Layout.of`` returns ``None`` for anything it does not cover (big-endian signals,
floats other than 32 or 64 bits, multiplexing): the codec refuses such a frame at load.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterable, Mapping, Sequence
from typing import Any, NamedTuple

from cantools.database.can import Message
from cantools.database.conversion import IdentityConversion, LinearIntegerConversion

_NUMBER = (int, float)  # a tuple: ``int | float`` would build a UnionType on every call
_IEEE = {32: struct.Struct("<f"), 64: struct.Struct("<d")}  # SIG_VALTYPE_ 1 and 2


class LayoutError(ValueError):
    """A value the layout cannot encode: missing, extra, non-numeric or out of range."""


class Field(NamedTuple):
    """One signal's place and conversion in the frame's integer (little-endian bit order)."""

    name: str
    shift: int  # start bit
    mask: int  # (1 << length) - 1
    sign_bit: int  # 1 << (length - 1) if signed, else 0
    scale: float | int
    offset: float | int
    integer: bool  # cantools' LinearIntegerConversion: exact divmod before rounding
    identity: bool  # scale 1, offset 0: raw is the value
    lo: float  # range with cantools' tolerance (scale * 1e-6); -inf/inf without one
    hi: float
    choices: frozenset[int]  # raw values of the VAL_ table (exempt from the range check)
    raw_lo: int  # raw range the bits can hold
    raw_hi: int
    ieee: int  # 32 or 64: an IEEE float signal (raw is its bit pattern); 0: an integer


def _field(signal: Any) -> Field:
    conversion = signal.conversion
    length = signal.length
    tolerance = abs(conversion.scale) * 1e-6
    lo = -float("inf") if signal.minimum is None else signal.minimum - tolerance
    hi = float("inf") if signal.maximum is None else signal.maximum + tolerance
    if conversion.is_float:  # raw is the bit pattern
        raw_lo, raw_hi = 0, (1 << length) - 1
    elif signal.is_signed:
        raw_lo, raw_hi = -(1 << (length - 1)), (1 << (length - 1)) - 1
    else:
        raw_lo, raw_hi = 0, (1 << length) - 1
    return Field(
        name=signal.name,
        shift=signal.start,
        mask=(1 << length) - 1,
        sign_bit=(1 << (length - 1)) if signal.is_signed else 0,
        scale=conversion.scale,
        offset=conversion.offset,
        integer=isinstance(conversion, LinearIntegerConversion),
        identity=isinstance(conversion, IdentityConversion),
        lo=lo,
        hi=hi,
        choices=frozenset(int(k) for k in (signal.choices or {})),
        raw_lo=raw_lo,
        raw_hi=raw_hi,
        ieee=length if conversion.is_float else 0,
    )


class Layout:
    """Encode and decode one frame as a single little-endian integer.

    ``encode`` and ``decode`` are generated per frame at load (as ``dataclasses`` and
    ``namedtuple`` generate theirs): straight-line code with the DBC's constants bound, about
    3x fewer interpreter steps than a loop over the fields.
    """

    def __init__(self, message: Message) -> None:
        self.name = message.name
        self.length = message.length
        self.fields = tuple(_field(s) for s in message.signals)
        self.names = frozenset(f.name for f in self.fields)
        self.encode = self._compile_encode()  # type: ignore[method-assign]
        self.decode = self._compile_decode()  # type: ignore[method-assign]

    @classmethod
    def of(cls, message: Message) -> Layout | None:
        """The layout of ``message``, or None where it must stay with cantools."""
        if message.is_container or message.is_multiplexed():
            return None
        for s in message.signals:
            if s.byte_order != "little_endian" or (s.conversion.is_float
                                                    and s.length not in _IEEE):
                return None
            if s.start + s.length > 8 * message.length:
                return None
        return cls(message)

    def encode(self, values: dict[str, Any], check: bool = True) -> bytes:
        """Bytes of ``values`` (SI, every signal); as ``Message.encode(scaling=True,
        strict=check, padding=False)``, but numbers only (no choice names). Raises
        ``LayoutError``, worded by ``refusal``."""
        raise NotImplementedError  # replaced per instance by the generated function

    def decode(self, data: bytes) -> dict[str, float | int]:
        """Scaled values of ``data`` (exactly ``length`` bytes), as cantools'
        ``decode(scaling=True, decode_choices=False)``: int for identity and integer scales."""
        raise NotImplementedError  # replaced per instance by the generated function

    # -- code generation -------------------------------------------------------------------

    def _namespace(self) -> dict[str, Any]:
        ns: dict[str, Any] = {"_NUMBER": _NUMBER, "_INF": float("inf"), "_names": self.names,
                              "_fail": self._fail, "_float_bits": _float_bits,
                              "_bits_float": _bits_float}
        for i, f in enumerate(self.fields):
            ns.update({f"lo{i}": f.lo, f"hi{i}": f.hi, f"ch{i}": f.choices, f"sc{i}": f.scale,
                       f"of{i}": f.offset})
        return ns

    def _fail(self, values: dict[str, Any], check: bool) -> None:
        """The generated ``encode``'s error path: ``LayoutError`` with ``refusal``'s reason."""
        raise LayoutError(self.refusal(values, self.names, check))

    def refusal(self, values: Mapping[str, Any], names: Iterable[str], check: bool) -> str:
        """Why ``values`` (exactly the signals ``names``) cannot be encoded, in words: a missing
        or (``check``) unknown signal, a non-number, a non-finite value, a value out of range
        (``check``) or too large for its bits."""
        wanted = frozenset(names)
        missing = sorted(wanted - values.keys())
        extra = sorted(values.keys() - wanted)
        if missing or (check and extra):
            return f"{self.name}: missing {missing}, unknown {extra}"
        for f in self.fields:
            if f.name not in wanted:
                continue
            value = values[f.name]
            if not isinstance(value, _NUMBER):
                return f"{self.name}.{f.name}: not a number: {value!r}"
            if not math.isfinite(value):
                return f"{self.name}.{f.name}: not finite: {value}"
            try:
                raw: int | None = _raw(f, value)
            except OverflowError:  # a float beyond the IEEE signal's range
                raw = None
            if check and (value < f.lo or value > f.hi) and raw not in f.choices:
                return f"{self.name}.{f.name}: {value} outside [{f.lo}, {f.hi}]"
            if raw is None:
                return f"{self.name}.{f.name}: {value} does not fit a {f.ieee}-bit float"
            if not f.raw_lo <= raw <= f.raw_hi:
                return f"{self.name}.{f.name}: raw {raw} does not fit the signal"
        return f"{self.name}: cannot encode {dict(values)}"

    def _compile_encode(self) -> Any:
        lines = ["def encode(values, check=True):",
                 "    if check and values.keys() != _names:",
                 "        _fail(values, check)",
                 "    try:"]
        for i, f in enumerate(self.fields):
            lines.append(f"        v{i} = values[{f.name!r}]")
            lines.append(f"        if not isinstance(v{i}, _NUMBER): raise TypeError")
            lines += _raw_lines(i, f, "        ")
        lines += ["    except (KeyError, TypeError, ValueError, OverflowError):",
                  "        _fail(values, check)",
                  f"    return ({_word(enumerate(self.fields))}).to_bytes({self.length}, 'little')"]
        return self._exec(lines, "encode")

    def _compile_decode(self) -> Any:
        lines = ["def decode(data):", "    w = int.from_bytes(data, 'little')"]
        items = []
        for i, f in enumerate(self.fields):
            lines += _unpack_lines(i, f)
            items.append(f"{f.name!r}: {_value(i, f, si=False)}")
        lines.append("    return {" + ", ".join(items) + "}")
        return self._exec(lines, "decode")

    # -- the codec's fused paths: payload only, its E2E signals apart --------------------------

    def compile_pack(self, payload: Sequence[str],
                     clamps: Mapping[str, tuple[float, float]]) -> Any:
        """``pack(values, check, saturate) -> int``: the frame's integer with only the
        ``payload`` signals set (the others 0), from ``values`` holding exactly those.

        ``encode``'s rules, plus: a non-finite value is refused, and ``saturate`` first clamps
        the signals in ``clamps`` to their (lo, hi). Anything irregular raises (KeyError,
        TypeError, ValueError or OverflowError, without a message): the codec then asks
        ``refusal`` why, for its ``EncodeError``.
        """
        fields = [self.field(name) for name in payload]
        lines = ["def pack(values, check, saturate):",
                 f"    if len(values) != {len(fields)}: raise KeyError"]
        for i, f in fields:
            lines.append(f"    v{i} = values[{f.name!r}]")
            lines.append(f"    if not isinstance(v{i}, _NUMBER) or not -_INF < v{i} < _INF:"
                         " raise ValueError")
            if f.name in clamps:
                lo, hi = clamps[f.name]
                lines.append(f"    if saturate: v{i} = {lo!r} if v{i} < {lo!r} else "
                             f"{hi!r} if v{i} > {hi!r} else v{i}")
            lines += _raw_lines(i, f, "    ")
        lines.append(f"    return {_word(fields) or '0'}")
        return self._exec(lines, "pack")

    def compile_unpack(self, payload: Sequence[str], apart: Sequence[str],
                       limits: Sequence[tuple[str, float, float]]) -> Any:
        """``unpack(data) -> (signals, raw, in_range)``: the ``payload`` signals as ``decode``
        gives them but every scaled one a float (the codec's SI values), the raw integers of
        the ``apart`` signals (the codec's crc, counter, mac) as a tuple, and whether every
        signal in ``limits`` lies in its range."""
        fields = [self.field(name) for name in payload]
        index = {f.name: i for i, f in fields}
        lines = ["def unpack(data):", "    w = int.from_bytes(data, 'little')"]
        for i, f in fields:
            lines += _unpack_lines(i, f)
            lines.append(f"    v{i} = {_value(i, f, si=True)}")
        raws = []
        for name in apart:
            i, f = self.field(name)
            raws.append(f"(w >> {f.shift}) & {f.mask}")
        checks = [f"{lo!r} <= v{index[name]} <= {hi!r}" for name, lo, hi in limits]
        items = ", ".join(f"{f.name!r}: v{i}" for i, f in fields)
        lines.append(f"    return {{{items}}}, ({', '.join(raws)},), "
                     f"{' and '.join(checks) or 'True'}")
        return self._exec(lines, "unpack")

    def field(self, name: str) -> tuple[int, Field]:
        """(index, field) of signal ``name``."""
        for i, f in enumerate(self.fields):
            if f.name == name:
                return i, f
        raise KeyError(f"{self.name}: no signal {name!r}")

    def _exec(self, lines: list[str], name: str) -> Any:
        ns = self._namespace()
        exec(compile("\n".join(lines), f"<dbc layout {self.name}.{name}>", "exec"), ns)
        return ns[name]


def _raw_lines(i: int, f: Field, indent: str) -> list[str]:
    """Generated code: raw ``r{i}`` of value ``v{i}`` by ``_raw``'s rules, range-checked."""
    if f.ieee:
        scaled = f"v{i}" if f.identity else f"(v{i} - of{i}) / sc{i}"
        lines = [f"r{i} = _float_bits({scaled}, {f.ieee})",
                 f"if check and (v{i} < lo{i} or v{i} > hi{i}): raise ValueError"]
        return [indent + line for line in lines]
    if f.identity:
        lines = [f"r{i} = round(v{i})"]
    elif f.integer:  # as cantools: exact when the scale divides (value - offset)
        lines = [f"q{i}, m{i} = divmod(v{i} - of{i}, sc{i})",
                 f"r{i} = round(q{i} if m{i} == 0 else (v{i} - of{i}) / sc{i})"]
    else:
        lines = [f"r{i} = round((v{i} - of{i}) / sc{i})"]
    lines += [f"if check and (v{i} < lo{i} or v{i} > hi{i}) and r{i} not in ch{i}:"
              " raise ValueError",
              f"if not {f.raw_lo} <= r{i} <= {f.raw_hi}: raise ValueError"]
    return [indent + line for line in lines]


def _word(fields: Iterable[tuple[int, Field]]) -> str:
    """Generated code: the frame's integer from the raw ``r{i}`` of (index, field) pairs."""
    return " | ".join(f"((r{i} & {f.mask}) << {f.shift})" for i, f in fields)


def _unpack_lines(i: int, f: Field) -> list[str]:
    """Generated code: raw ``r{i}`` of field ``f`` out of the frame's integer ``w``."""
    lines = [f"    r{i} = (w >> {f.shift}) & {f.mask}"]
    if f.ieee:
        lines.append(f"    r{i} = _bits_float(r{i}, {f.ieee})")
    elif f.sign_bit:
        lines.append(f"    if r{i} & {f.sign_bit}: r{i} -= {f.mask + 1}")
    return lines


def _value(i: int, f: Field, si: bool) -> str:
    """Generated code: the value of raw ``r{i}`` (``si``: scaled signals as float, as the
    codec's ``to_float``)."""
    value = f"r{i}" if f.identity else f"r{i} * sc{i} + of{i}"
    if si and not (f.scale == 1 and f.offset == 0):
        value = f"float({value})"
    return value


def _raw(f: Field, value: float | int) -> int:
    """cantools' scaled-to-raw conversion of one value (rounded to the integer grid; an IEEE
    float signal's bit pattern)."""
    if f.ieee:
        return _float_bits(value if f.identity else (value - f.offset) / f.scale, f.ieee)
    if f.identity:
        return round(value)
    if f.integer:
        q, r = divmod(value - f.offset, f.scale)
        return round(q if r == 0 else (value - f.offset) / f.scale)
    return round((value - f.offset) / f.scale)


def _float_bits(value: float, bits: int) -> int:
    """The IEEE bit pattern of ``value`` as a ``bits``-bit float (OverflowError beyond it)."""
    return int.from_bytes(_IEEE[bits].pack(value), "little")


def _bits_float(raw: int, bits: int) -> float:
    """The float whose ``bits``-bit IEEE pattern is ``raw``."""
    value: float = _IEEE[bits].unpack(raw.to_bytes(bits // 8, "little"))[0]
    return value
