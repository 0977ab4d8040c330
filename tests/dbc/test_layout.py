"""The precompiled layouts agree with cantools byte for byte and value for value."""

from __future__ import annotations

import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dbc.codec import DEFAULT_DBC, Codec
from dbc.layout import Layout, LayoutError

DB = cantools.database.load_file(str(DEFAULT_DBC), database_format="dbc", strict=True)
MESSAGES = sorted(DB.messages, key=lambda m: m.frame_id)
PROPS = settings(derandomize=True, max_examples=300, deadline=None)


@st.composite
def in_range_values(draw: st.DrawFn, message) -> dict:
    """Every signal of ``message`` inside its DBC range: ints for identity, floats else."""
    out = {}
    for s in message.signals:
        c = s.conversion
        if c.scale == 1 and c.offset == 0:
            out[s.name] = draw(st.integers(int(s.minimum), int(s.maximum)))
        else:
            out[s.name] = draw(st.floats(s.minimum, s.maximum, allow_nan=False))
    return out


def test_every_frame_of_the_dbc_has_a_layout() -> None:
    assert all(Layout.of(m) is not None for m in MESSAGES)
    assert all(Codec.load().frames[m.name].layout is not None for m in MESSAGES)


@pytest.mark.parametrize("message", MESSAGES, ids=[m.name for m in MESSAGES])
@PROPS
@given(data=st.data())
def test_encode_is_byte_identical_to_cantools(message, data) -> None:
    values = data.draw(in_range_values(message))
    layout = Layout.of(message)
    expected = message.encode(values, scaling=True, padding=False, strict=True)
    assert layout.encode(values) == expected
    assert layout.encode(values, check=False) == expected


@pytest.mark.parametrize("message", MESSAGES, ids=[m.name for m in MESSAGES])
@PROPS
@given(data=st.data())
def test_decode_equals_cantools_with_types(message, data) -> None:
    raw = data.draw(st.binary(min_size=message.length, max_size=message.length))
    got = Layout.of(message).decode(raw)
    expected = message.decode(raw, decode_choices=False, scaling=True)
    assert got == expected
    assert [type(v) for v in got.values()] == [type(expected[k]) for k in got]


def test_exact_values_on_the_grid_and_rounding_between() -> None:
    pres = DB.get_message_by_name("PRES_FB")
    layout = Layout.of(pres)
    base = {"crc": 0, "counter": 0, "status": 0, "p1": 0.0, "p2": 0.0, "ps": 0.0}
    for p in (-1e5, 0.0, 1234.0, 1234.49999, 1234.5, 1235.5, 49_999_000.0, 50_000_000.0):
        values = {**base, "p1": p}
        assert layout.encode(values) == pres.encode(values, scaling=True, padding=False)


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"position": 0.3}, "outside"),
        ({"position": "far"}, "not a number"),
        ({"status": 16}, "outside"),
    ],
)
def test_encode_refuses_what_cantools_refuses(change: dict, match: str) -> None:
    pos = DB.get_message_by_name("POS_FB")
    values = {"crc": 0, "counter": 0, "status": 0, "position": 0.0, **change}
    with pytest.raises(LayoutError, match=match):
        Layout.of(pos).encode(values)
    with pytest.raises((cantools.database.errors.EncodeError, TypeError, ValueError, KeyError)):
        pos.encode(values, scaling=True, strict=True)


def test_missing_and_extra_signals_are_refused_only_when_checking() -> None:
    pos = Layout.of(DB.get_message_by_name("POS_FB"))
    with pytest.raises(LayoutError, match="missing"):
        pos.encode({"crc": 0, "counter": 0, "status": 0})
    with pytest.raises(LayoutError, match="unknown"):
        pos.encode({"crc": 0, "counter": 0, "status": 0, "position": 0.0, "x": 1})
    assert len(pos.encode({"crc": 0, "counter": 0, "status": 0, "position": 0.0, "x": 1},
                          check=False)) == 5


def test_raw_overflow_is_refused_even_without_the_range_check() -> None:
    pos = Layout.of(DB.get_message_by_name("POS_FB"))
    with pytest.raises(LayoutError, match="does not fit"):
        pos.encode({"crc": 0, "counter": 0, "status": 0, "position": 1.0}, check=False)


def test_frames_a_layout_does_not_cover_go_to_cantools() -> None:
    text = """VERSION ""
BS_:
BU_: A
BO_ 100 BE: 2 A
 SG_ value : 7|16@0+ (1,0) [0|65535] "" A
BO_ 101 F32: 4 A
 SG_ value : 0|32@1- (1,0) [0|0] "" A
SIG_VALTYPE_ 101 value : 1;
"""
    db = cantools.database.load_string(text, database_format="dbc")
    assert Layout.of(db.get_message_by_name("BE")) is None
    assert Layout.of(db.get_message_by_name("F32")) is None


@pytest.mark.parametrize("message", MESSAGES, ids=[m.name for m in MESSAGES])
@PROPS
@given(data=st.data())
def test_decode_si_is_decode_with_scaled_signals_as_float(message, data) -> None:
    raw = data.draw(st.binary(min_size=message.length, max_size=message.length))
    layout = Layout.of(message)
    exact, si = layout.decode(raw), layout.decode_si(raw)
    assert si == exact
    for s in message.signals:
        identity = s.conversion.scale == 1 and s.conversion.offset == 0
        assert type(si[s.name]) is (int if identity else float), s.name


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
@pytest.mark.parametrize("check", [True, False])
def test_non_finite_values_raise_layout_error(bad: float, check: bool) -> None:
    pos = Layout.of(DB.get_message_by_name("POS_FB"))
    with pytest.raises(LayoutError):
        pos.encode({"crc": 0, "counter": 0, "status": 0, "position": bad}, check=check)
