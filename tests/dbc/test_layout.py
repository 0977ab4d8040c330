"""The precompiled layouts agree with cantools byte for byte and value for value."""

from __future__ import annotations

import can
import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dbc.codec import DEFAULT_DBC, Codec
from dbc.frames import EncodeError
from dbc.layout import Layout, LayoutError
from tests.support.e2e import reference_frame_crc
from tests.support.reference_codec import reference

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


@pytest.mark.slow  # the equivalence sweep: `make test-slow`
@pytest.mark.parametrize("message", MESSAGES, ids=[m.name for m in MESSAGES])
@PROPS
@given(data=st.data())
def test_encode_is_byte_identical_to_cantools(message, data) -> None:
    values = data.draw(in_range_values(message))
    layout = Layout.of(message)
    expected = message.encode(values, scaling=True, padding=False, strict=True)
    assert layout.encode(values) == expected
    assert layout.encode(values, check=False) == expected


@pytest.mark.slow  # the equivalence sweep: `make test-slow`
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
    base = {"crc": 0, "counter": 0, "pres_status": 0, "p1": 0.0, "p2": 0.0, "ps": 0.0}
    for p in (-1e5, 0.0, 1234.0, 1234.49999, 1234.5, 1235.5, 49_999_000.0, 50_000_000.0):
        values = {**base, "p1": p}
        assert layout.encode(values) == pres.encode(values, scaling=True, padding=False)


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"position": 0.3}, "outside"),
        ({"position": "far"}, "not a number"),
        ({"pos_status": 16}, "outside"),
    ],
)
def test_encode_refuses_what_cantools_refuses(change: dict, match: str) -> None:
    pos = DB.get_message_by_name("POS_FB")
    values = {"crc": 0, "counter": 0, "pos_status": 0, "position": 0.0, "pos_tag": 0, **change}
    with pytest.raises(LayoutError, match=match):
        Layout.of(pos).encode(values)
    with pytest.raises((cantools.database.errors.EncodeError, TypeError, ValueError, KeyError)):
        pos.encode(values, scaling=True, strict=True)


def test_missing_and_extra_signals_are_refused_only_when_checking() -> None:
    pos = Layout.of(DB.get_message_by_name("POS_FB"))
    with pytest.raises(LayoutError, match="missing"):
        pos.encode({"crc": 0, "counter": 0, "pos_status": 0, "pos_tag": 0})
    extra = {"crc": 0, "counter": 0, "pos_status": 0, "position": 0.0, "pos_tag": 0, "x": 1}
    with pytest.raises(LayoutError, match="unknown"):
        pos.encode(extra)
    assert len(pos.encode(extra, check=False)) == 8


def test_raw_overflow_is_refused_even_without_the_range_check() -> None:
    pos = Layout.of(DB.get_message_by_name("POS_FB"))
    with pytest.raises(LayoutError, match="does not fit"):
        pos.encode({"crc": 0, "counter": 0, "pos_status": 0, "position": 1.0, "pos_tag": 0},
                   check=False)


def test_big_endian_frames_have_no_layout_and_ieee_floats_match_cantools() -> None:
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
    assert Layout.of(db.get_message_by_name("BE")) is None  # the codec refuses it at load
    f32 = db.get_message_by_name("F32")
    layout = Layout.of(f32)
    for value in (1.5, -2.75e-3, 0.0):
        expected = f32.encode({"value": value}, scaling=True, padding=False, strict=False)
        assert layout.encode({"value": value}, check=False) == expected
        assert layout.decode(expected) == f32.decode(expected, decode_choices=False)


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
@pytest.mark.parametrize("check", [True, False])
def test_non_finite_values_raise_layout_error(bad: float, check: bool) -> None:
    pos = Layout.of(DB.get_message_by_name("POS_FB"))
    with pytest.raises(LayoutError):
        pos.encode({"crc": 0, "counter": 0, "pos_status": 0, "position": bad, "pos_tag": 0},
                   check=check)


# -- the codec's fused paths (payload only, E2E signals apart) against the checked ones ------

KEY = bytes(range(16))
FUSED = settings(derandomize=True, max_examples=120, deadline=None)


def _slow(fv: int) -> Codec:
    """A codec whose frames cantools packs and unpacks (the reference for the generated ones)."""
    return reference(Codec.load(secoc_key=KEY, fv=fv))


# one pair for all examples (a DBC load each is slow): they fail and count together
FAST, SLOW = Codec.load(secoc_key=KEY, fv=1234), _slow(1234)


@st.composite
def wide_values(draw: st.DrawFn, spec) -> dict:
    """Payload values in, near and beyond the DBC range, non-finite ones now and then."""
    out = {}
    for name in spec.payload:
        s = spec.message.get_signal_by_name(name)
        span = (s.maximum - s.minimum) or 1.0
        if s.conversion.scale == 1 and s.conversion.offset == 0:
            out[name] = draw(st.integers(int(s.minimum - span), int(s.maximum + span)))
        else:
            out[name] = draw(st.one_of(
                st.floats(s.minimum - 0.1 * span, s.maximum + 0.1 * span),
                st.floats(allow_nan=True, allow_infinity=True)))
    return out


@pytest.mark.slow  # the equivalence sweep: `make test-slow`
@pytest.mark.parametrize("message", MESSAGES, ids=[m.name for m in MESSAGES])
@PROPS
@given(data=st.data())
def test_unpack_is_decode_with_scaled_signals_as_float(message, data) -> None:
    raw = data.draw(st.binary(min_size=message.length, max_size=message.length))
    layout = Layout.of(message)
    spec = FAST.frames[message.name]
    exact = layout.decode(raw)
    si, apart, _ = spec.unpack(raw)
    assert si == {k: exact[k] for k in spec.payload}
    assert apart[:2] == (exact["crc"], exact["counter"])
    for name in spec.payload:
        s = message.get_signal_by_name(name)
        identity = s.conversion.scale == 1 and s.conversion.offset == 0
        assert type(si[name]) is (int if identity else float), name


@pytest.mark.slow  # the equivalence sweep: `make test-slow`
@pytest.mark.parametrize("name", sorted(FAST.frames))
@FUSED
@given(data=st.data(), saturate=st.booleans())
def test_fused_encode_is_the_checked_encode(name: str, data, saturate: bool) -> None:
    fast, slow = FAST, SLOW
    values = data.draw(wide_values(fast.frames[name]))
    try:
        expected = slow.encode(name, values, saturate=saturate)
    except EncodeError:
        with pytest.raises(EncodeError):
            fast.encode(name, values, saturate=saturate)
        return
    got = fast.encode(name, values, saturate=saturate)
    assert got.data == expected.data and got.arbitration_id == expected.arbitration_id
    assert fast.next_counter(name) == slow.next_counter(name)


@pytest.mark.slow  # the equivalence sweep: `make test-slow`
@pytest.mark.parametrize("name", sorted(FAST.frames))
@FUSED
@given(data=st.data())
def test_fused_decode_is_the_checked_decode(name: str, data) -> None:
    spec = FAST.frames[name]
    raw = data.draw(st.binary(min_size=spec.length, max_size=spec.length))
    if data.draw(st.booleans()):  # a valid CRC half of the time
        raw = bytearray(raw)
        raw[spec.crc_index] = reference_frame_crc(spec.data_id, raw, spec.crc_index)
    msg = can.Message(arbitration_id=spec.frame_id, is_extended_id=False, data=raw)
    got, expected = FAST.receiver().decode(msg), SLOW.receiver().decode(msg)
    assert got == expected
    assert [type(v) for v in got.signals.values()] == [
        type(expected.signals[k]) for k in got.signals]


def test_valve_command_and_sync_take_the_fused_path_to_the_same_bytes() -> None:
    fast, slow = Codec.load(secoc_key=KEY, fv=99), _slow(99)
    for u in (-11.0, -3.25, 0.0, 0.0004, 7.5, 12.0):
        for codec_ in (fast, slow):
            codec_.encode_secoc_sync()
        assert fast.encode_secoc_sync().data == slow.encode_secoc_sync().data
        got = fast.encode_valve_command(u, enable=u > 0, fb_counter=5)
        assert got.data == slow.encode_valve_command(u, enable=u > 0, fb_counter=5).data
    assert fast.frames["VALVE_CMD"].pack is not None
