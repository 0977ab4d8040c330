"""Property-based fuzz of the receiver: whatever arrives, decode returns a status, never raises."""

from __future__ import annotations

import can
from hypothesis import given, settings
from hypothesis import strategies as st

from dbc.codec import Codec
from dbc.enums import Status
from dbc.receiver import Decoded
from tests.support.e2e import reference_frame_crc

CODEC = Codec.load()
KNOWN_IDS = sorted(CODEC.by_id)
FUZZ = settings(derandomize=True, max_examples=400, deadline=None)


@st.composite
def frames(draw: st.DrawFn) -> can.Message:
    """Anything a bus could hand over, known IDs and lengths drawn often."""
    extended = draw(st.booleans())
    ident = draw(
        st.one_of(st.sampled_from(KNOWN_IDS), st.integers(0, 0x1FFFFFFF if extended else 0x7FF))
    )
    data = draw(st.binary(min_size=0, max_size=64))
    dlc = draw(st.one_of(st.just(len(data)), st.integers(0, 64)))
    return can.Message(
        arbitration_id=ident,
        is_extended_id=extended,
        is_remote_frame=draw(st.booleans()) and draw(st.booleans()),
        is_error_frame=draw(st.booleans()) and draw(st.booleans()),
        is_fd=len(data) > 8,
        data=data,
        dlc=dlc,
        check=False,
    )


@FUZZ
@given(st.lists(frames(), min_size=1, max_size=20))
def test_decode_never_raises(msgs: list[can.Message]) -> None:
    rx = CODEC.receiver()
    for msg in msgs:
        result = rx.decode(msg)
        assert isinstance(result, Decoded) and isinstance(result.status, Status)
        if result.status in (Status.CRC_ERROR, Status.WRONG_LENGTH, Status.UNKNOWN_ID):
            assert result.signals == {} and result.counter == -1
        else:
            assert 0 <= result.counter <= 15
            assert set(result.signals) == set(CODEC.by_id[msg.arbitration_id].payload)


@FUZZ
@given(st.sampled_from(KNOWN_IDS), st.data())
def test_random_payload_of_the_right_length_passes_only_with_its_crc(
    frame_id: int, data: st.DataObject
) -> None:
    spec = CODEC.by_id[frame_id]
    payload = data.draw(st.binary(min_size=spec.length, max_size=spec.length))
    result = CODEC.receiver().decode(
        can.Message(arbitration_id=frame_id, is_extended_id=False, data=payload)
    )
    crc_ok = payload[spec.crc_index] == reference_frame_crc(spec.data_id, payload, spec.crc_index)
    assert (result.status is not Status.CRC_ERROR) == crc_ok
    if crc_ok:
        assert result.status in (Status.OK, Status.OUT_OF_RANGE)
        assert set(result.signals) == set(spec.payload)


@FUZZ
@given(
    st.floats(-10.0, 10.0),
    st.floats(-0.2, 0.2),
    st.lists(st.floats(-1e5, 5e7), min_size=3, max_size=3),
)
def test_hot_frames_round_trip_within_resolution(u: float, y: float, p: list[float]) -> None:
    rx = CODEC.receiver()
    assert abs(rx.decode(CODEC.encode_valve_command(u)).signals["command"] - u) <= 0.00025 + 1e-12
    assert abs(rx.decode(CODEC.encode_position(y)).signals["position"] - y) <= 0.5e-7 + 1e-12
    signals = rx.decode(CODEC.encode_pressures(*p)).signals
    assert all(abs(signals[k] - v) <= 500.0 for k, v in zip(("p1", "p2", "ps"), p, strict=True))
