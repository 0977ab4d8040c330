"""Precompiled bit layouts of the DBC's frames: the codec's fast encode and decode.

cantools' generic path (signal dicts through ``bitstruct``, choices, multiplexers, padding
masks) costs 10-15 us per frame, most of a 1 kHz tick's budget. A classic frame whose signals
are all little-endian integers (every frame of ``rac_bench.dbc``) is one integer of at most 64
bits, so ``Layout`` keeps, per signal, what cantools derived from the DBC at load (start bit,
length, sign, scale, offset, range) and packs or unpacks with shifts and masks.

The DBC stays the truth: a layout is built only from the cantools ``Message``, reproduces its
rounding and range rules (``tests/dbc/test_layout.py`` holds both byte-identical over random
values), and ``Layout.of`` returns ``None`` for anything it does not cover (big-endian or IEEE
float signals, multiplexing), which the codec then hands to cantools.
"""

from __future__ import annotations

from typing import Any, NamedTuple

from cantools.database.can import Message
from cantools.database.conversion import IdentityConversion, LinearIntegerConversion

_NUMBER = (int, float)  # a tuple: ``int | float`` would build a UnionType on every call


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


def _field(signal: Any) -> Field:
    conversion = signal.conversion
    length = signal.length
    tolerance = abs(conversion.scale) * 1e-6
    lo = -float("inf") if signal.minimum is None else signal.minimum - tolerance
    hi = float("inf") if signal.maximum is None else signal.maximum + tolerance
    if signal.is_signed:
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
        #: as ``decode``, but every scaled signal a float (the codec's SI values)
        self.decode_si = self._compile_decode(si=True)

    @classmethod
    def of(cls, message: Message) -> Layout | None:
        """The layout of ``message``, or None where it must stay with cantools."""
        if message.is_container or message.is_multiplexed():
            return None
        for s in message.signals:
            if s.byte_order != "little_endian" or s.conversion.is_float:
                return None
            if s.start + s.length > 8 * message.length:
                return None
        return cls(message)

    def encode(self, values: dict[str, Any], check: bool = True) -> bytes:
        """Bytes of ``values`` (SI, every signal); as ``Message.encode(scaling=True,
        strict=check, padding=False)``. Raises ``LayoutError``; a non-numeric value (a
        choice name) raises too, so the caller can hand it to cantools."""
        raise NotImplementedError  # replaced per instance by the generated function

    def decode(self, data: bytes) -> dict[str, float | int]:
        """Scaled values of ``data`` (exactly ``length`` bytes), as cantools'
        ``decode(scaling=True, decode_choices=False)``: int for identity and integer scales."""
        raise NotImplementedError  # replaced per instance by the generated function

    # -- code generation -------------------------------------------------------------------

    def _namespace(self) -> dict[str, Any]:
        ns: dict[str, Any] = {"_NUMBER": _NUMBER, "_names": self.names, "_fail": self._fail}
        for i, f in enumerate(self.fields):
            ns.update({f"lo{i}": f.lo, f"hi{i}": f.hi, f"ch{i}": f.choices, f"sc{i}": f.scale,
                       f"of{i}": f.offset})
        return ns

    def _fail(self, values: dict[str, Any], check: bool) -> None:
        """Why ``values`` cannot be encoded (the generated code's slow path): LayoutError."""
        if check and values.keys() != self.names:
            missing = sorted(self.names - values.keys())
            extra = sorted(values.keys() - self.names)
            raise LayoutError(f"{self.name}: missing {missing}, unknown {extra}")
        for f in self.fields:
            value = values[f.name]
            if not isinstance(value, _NUMBER):
                raise LayoutError(f"{self.name}.{f.name}: not a number: {value!r}")
            try:
                raw = _raw(f, value)
            except (ValueError, OverflowError):  # round() of nan or inf
                raise LayoutError(f"{self.name}.{f.name}: not finite: {value}") from None
            if check and not (f.lo <= value <= f.hi) and raw not in f.choices:
                raise LayoutError(f"{self.name}.{f.name}: {value} outside [{f.lo}, {f.hi}]")
            if not f.raw_lo <= raw <= f.raw_hi:
                raise LayoutError(f"{self.name}.{f.name}: raw {raw} does not fit the signal")
        raise AssertionError(f"{self.name}: _fail found nothing wrong")  # pragma: no cover

    def _compile_encode(self) -> Any:
        lines = ["def encode(values, check=True):",
                 "    if check and values.keys() != _names:",
                 "        _fail(values, check)",
                 "    try:"]
        word = []
        for i, f in enumerate(self.fields):
            lines.append(f"        v{i} = values[{f.name!r}]")
            lines.append(f"        if not isinstance(v{i}, _NUMBER): raise TypeError")
            if f.identity:
                lines.append(f"        r{i} = round(v{i})")
            elif f.integer:  # as cantools: exact when the scale divides (value - offset)
                lines.append(f"        q{i}, m{i} = divmod(v{i} - of{i}, sc{i})")
                lines.append(f"        r{i} = round(q{i} if m{i} == 0 else (v{i} - of{i}) / sc{i})")
            else:
                lines.append(f"        r{i} = round((v{i} - of{i}) / sc{i})")
            lines.append(f"        if check and not (lo{i} <= v{i} <= hi{i}) and r{i} not in ch{i}:"
                         " raise ValueError")
            lines.append(f"        if not {f.raw_lo} <= r{i} <= {f.raw_hi}: raise ValueError")
            word.append(f"((r{i} & {f.mask}) << {f.shift})")
        lines += ["    except (KeyError, TypeError, ValueError, OverflowError):",
                  "        _fail(values, check)",
                  f"    return ({' | '.join(word)}).to_bytes({self.length}, 'little')"]
        return self._exec(lines, "encode")

    def _compile_decode(self, si: bool = False) -> Any:
        lines = ["def decode(data):", "    w = int.from_bytes(data, 'little')"]
        items = []
        for i, f in enumerate(self.fields):
            lines.append(f"    r{i} = (w >> {f.shift}) & {f.mask}")
            if f.sign_bit:
                lines.append(f"    if r{i} & {f.sign_bit}: r{i} -= {f.mask + 1}")
            value = f"r{i}" if f.identity else f"r{i} * sc{i} + of{i}"
            if si and not (f.scale == 1 and f.offset == 0):  # as the codec's to_float
                value = f"float({value})"
            items.append(f"{f.name!r}: {value}")
        lines.append("    return {" + ", ".join(items) + "}")
        return self._exec(lines, "decode")

    def _exec(self, lines: list[str], name: str) -> Any:
        ns = self._namespace()
        exec(compile("\n".join(lines), f"<dbc layout {self.name}.{name}>", "exec"), ns)
        return ns[name]


def _raw(f: Field, value: float | int) -> int:
    """cantools' scaled-to-raw conversion of one value (rounded to the integer grid)."""
    if f.identity:
        return round(value)
    if f.integer:
        q, r = divmod(value - f.offset, f.scale)
        return round(q if r == 0 else (value - f.offset) / f.scale)
    return round((value - f.offset) / f.scale)
