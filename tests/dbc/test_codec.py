"""Codec: round trips, the receiver's statuses, encode errors, DBC rules, a virtual bus."""

from __future__ import annotations

import math
import random
from typing import Any

import can
import cantools
import pytest

from dbc.codec import DEFAULT_DBC, Codec
from dbc.enums import ControllerState, Status, ValveMode
from dbc.frames import DatabaseError, EncodeError, FrameSpec
from tests.support.e2e import reference_frame_crc

DBC_TEXT = DEFAULT_DBC.read_text()


def codec_from(text: str) -> Codec:
    """A codec for a variant of the DBC text."""
    return Codec(cantools.database.load_string(text, database_format="dbc", strict=True))


def sample_signals(spec: FrameSpec, rng: random.Random) -> dict[str, Any]:
    """Valid payload values: a VAL_ entry for enumerations, uniform in [min, max] otherwise."""
    values: dict[str, Any] = {}
    for s in spec.message.signals:
        if s.name in ("crc", "counter", "mac"):  # set by the codec
            continue
        if s.choices:
            values[s.name] = rng.choice(sorted(int(k) for k in s.choices))
        elif s.conversion.scale == 1 and s.conversion.offset == 0:
            values[s.name] = rng.randint(int(s.minimum), int(s.maximum))
        else:
            values[s.name] = rng.uniform(s.minimum, s.maximum)
    return values


def assert_within_resolution(spec: FrameSpec, sent: dict[str, Any], got: dict[str, Any]) -> None:
    """Every decoded value within half a step of what was sent."""
    assert got.keys() == sent.keys()
    for name, value in sent.items():
        scale = spec.message.get_signal_by_name(name).conversion.scale
        assert abs(got[name] - value) <= abs(scale) / 2 * (1 + 1e-9), (spec.name, name)


@pytest.fixture
def codec() -> Codec:
    return Codec.load()


def test_round_trip_of_every_frame_within_resolution(codec: Codec) -> None:
    rng = random.Random(1)
    rx = codec.receiver()
    for spec in codec.frames.values():
        samples = [sample_signals(spec, rng) for _ in range(60)]
        for extreme in ("minimum", "maximum"):
            edge = sample_signals(spec, rng)
            for s in spec.message.signals:
                if s.name in edge and not s.choices:
                    edge[s.name] = getattr(s, extreme)
            samples.append(edge)
        for values in samples:
            msg = codec.encode(spec.name, values)
            assert (msg.arbitration_id, msg.dlc, msg.is_extended_id) == (
                spec.frame_id,
                spec.length,
                False,
            )
            result = rx.decode(msg)
            assert result.status is Status.OK, (spec.name, values, result)
            assert result.ok and result.name == spec.name
            assert_within_resolution(spec, values, result.signals)


def test_scaled_signals_decode_as_float_and_enumerations_as_int(codec: Codec) -> None:
    rx = codec.receiver()
    pres = rx.decode(codec.encode_pressures(35e5, 34e5, 70e5)).signals
    assert all(type(pres[k]) is float for k in ("p1", "p2", "ps"))
    assert pres == {"pres_status": 0, "p1": 35e5, "p2": 34e5, "ps": 70e5}
    status = rx.decode(
        codec.encode(
            "CTRL_STATUS",
            {
                "state": ControllerState.RUNNING,
                "fault_code": 0,
                "overrun_count": 3,
                "rx_error_count": 0,
            },
        )
    ).signals
    assert type(status["state"]) is int and status["state"] == ControllerState.RUNNING


def test_hot_path_helpers(codec: Codec) -> None:
    rx = codec.receiver()
    valve = rx.decode(codec.encode_valve_command(2.5, enable=False, mode=ValveMode.HOLD))
    assert valve.ok and valve.signals == {"enable": 0, "valve_mode": 1, "command": 2.5,
                                          "fb_counter": 0}
    pos = rx.decode(codec.encode_position(-0.123456))
    assert pos.ok and pos.signals["position"] == pytest.approx(-0.123456, abs=5e-8)


def test_valve_command_saturates_and_refuses_nan(codec: Codec) -> None:
    rx = codec.receiver()
    assert rx.decode(codec.encode_valve_command(12.0)).signals["command"] == 10.0
    assert rx.decode(codec.encode_valve_command(-math.inf)).signals["command"] == -10.0
    with pytest.raises(EncodeError, match="not finite"):
        codec.encode_valve_command(math.nan)


def test_valve_command_carries_the_feedback_counter(codec: Codec) -> None:
    rx = codec.receiver()
    spec = codec.frame("VALVE_CMD")
    fb = spec.message.get_signal_by_name("fb_counter")
    assert (spec.length, fb.start, fb.length, fb.is_signed) == (8, 32, 4, False)  # byte 4 low
    for n in (0, 7, 15):
        result = rx.decode(codec.encode_valve_command(1.0, fb_counter=n))
        assert result.ok and result.signals["fb_counter"] == n
        assert type(result.signals["fb_counter"]) is int
    with pytest.raises(EncodeError, match="VALVE_CMD"):
        codec.encode_valve_command(1.0, fb_counter=16)


def test_next_counter_is_the_counter_the_next_frame_carries(codec: Codec) -> None:
    rx = codec.receiver()
    for _ in range(20):
        expected = codec.next_counter("POS_FB")
        assert rx.decode(codec.encode_position(0.0)).counter == expected
    assert codec.next_counter("POS_FB") == 20 % 16
    assert codec.next_counter("PRES_FB") == 0
    with pytest.raises(KeyError, match="no frame"):
        codec.next_counter("NOPE")


def test_counters_are_per_frame_and_wrap_15_to_0(codec: Codec) -> None:
    rx = codec.receiver()
    valve = [rx.decode(codec.encode_valve_command(0.0)) for _ in range(40)]
    pos = rx.decode(codec.encode_position(0.0))
    assert [r.counter for r in valve] == [k % 16 for k in range(40)]
    assert all(r.status is Status.OK for r in valve)
    assert pos.counter == 0 and pos.ok


def test_corrupted_bit_anywhere_gives_crc_error(codec: Codec) -> None:
    msg = codec.encode_pressures(35e5, 34e5, 70e5)
    for byte in range(msg.dlc):
        for bit in range(8):
            data = bytearray(msg.data)
            data[byte] ^= 1 << bit
            bad = can.Message(arbitration_id=msg.arbitration_id, is_extended_id=False, data=data)
            result = codec.receiver().decode(bad)
            assert result.status is Status.CRC_ERROR, (byte, bit)
            assert result.signals == {} and not result.ok


def test_frame_under_another_id_gives_crc_error(codec: Codec) -> None:
    """The data ID is in the CRC: a frame sent under the wrong ID does not pass."""
    msg = codec.encode_pressures(1e5, 1e5, 70e5)  # same length as VALVE_CMD
    assert msg.dlc == codec.frame("VALVE_CMD").length
    moved = can.Message(
        arbitration_id=codec.frame("VALVE_CMD").frame_id, is_extended_id=False, data=msg.data
    )
    assert codec.receiver().decode(moved).status is Status.CRC_ERROR


def test_repeated_counter(codec: Codec) -> None:
    rx = codec.receiver()
    msg = codec.encode_valve_command(1.0)
    assert rx.decode(msg).status is Status.OK
    repeat = rx.decode(msg)
    assert repeat.status is Status.COUNTER_REPEAT and repeat.counter == 0
    assert repeat.signals["command"] == 1.0  # authentic, for diagnosis
    assert rx.decode(codec.encode_valve_command(1.0)).status is Status.OK


def test_counter_jump_beyond_max_delta_then_resynchronises(codec: Codec) -> None:
    max_delta = codec.frame("VALVE_CMD").max_delta
    assert max_delta == 2
    rx = codec.receiver()
    assert rx.decode(codec.encode_valve_command(0.0)).ok  # counter 0
    codec.encode_valve_command(0.0)  # 1 lost
    assert rx.decode(codec.encode_valve_command(0.0)).ok  # 2: delta 2 allowed
    for _ in range(max_delta):
        codec.encode_valve_command(0.0)  # 3, 4 lost
    jump = rx.decode(codec.encode_valve_command(0.0))  # 5: delta 3
    assert jump.status is Status.COUNTER_JUMP and jump.counter == 5
    assert rx.decode(codec.encode_valve_command(0.0)).ok  # 6 follows 5


def test_reset_forgets_counters(codec: Codec) -> None:
    rx = codec.receiver()
    msg = codec.encode_valve_command(0.0)
    rx.decode(msg)
    rx.reset()
    assert rx.decode(msg).ok


@pytest.mark.parametrize(
    "change",
    [
        {"data": b"\x00\x00\x00"},
        {"data": bytes(6)},
        {"dlc": 3},
    ],
)
def test_wrong_length(codec: Codec, change: dict[str, Any]) -> None:
    msg = codec.encode_valve_command(0.0)
    fields = {
        "arbitration_id": msg.arbitration_id,
        "is_extended_id": False,
        "data": msg.data,
        "dlc": msg.dlc,
        **change,
    }
    if "data" in change:
        fields["dlc"] = len(change["data"])
    result = codec.receiver().decode(can.Message(check=False, **fields))
    assert result.status is Status.WRONG_LENGTH and result.name == "VALVE_CMD"


@pytest.mark.parametrize(
    "fields",
    [
        {"arbitration_id": 0x7FF, "is_extended_id": False},
        {"arbitration_id": 0x010, "is_extended_id": True},
        {"arbitration_id": 0x010, "is_extended_id": False, "is_remote_frame": True},
        {"arbitration_id": 0x010, "is_extended_id": False, "is_error_frame": True},
    ],
)
def test_unknown_id(codec: Codec, fields: dict[str, Any]) -> None:
    data = codec.encode_valve_command(0.0).data
    result = codec.receiver().decode(can.Message(data=data, check=False, **fields))
    assert result.status is Status.UNKNOWN_ID and result.name == "" and result.signals == {}


def test_out_of_range_value_with_a_valid_crc(codec: Codec) -> None:
    """A sender whose DBC allows +-0.8 m: CRC and counter pass, the range check does not."""
    wide = codec_from(DBC_TEXT.replace("(1E-007,0) [-0.2|0.2]", "(1E-007,0) [-0.8|0.8]"))
    rx = codec.receiver()
    result = rx.decode(wide.encode_position(0.3))
    assert result.status is Status.OUT_OF_RANGE
    assert result.signals["position"] == pytest.approx(0.3)
    assert rx.decode(wide.encode_position(0.1)).ok  # the counter went on


FLOAT_DBC = """VERSION ""
NS_ :
BS_:
BU_: A B
BO_ 100 F32: 6 A
 SG_ crc : 0|8@1+ (1,0) [0|255] "" B
 SG_ counter : 8|4@1+ (1,0) [0|15] "" B
 SG_ value : 16|32@1- (1,0) [-1000|1000] "m" B
BA_DEF_ BO_ "GenMsgCycleTime" INT 0 65535;
BA_DEF_ BO_ "E2EDataID" INT 0 65535;
BA_DEF_ BO_ "E2EMaxDeltaCounter" INT 1 14;
BA_DEF_DEF_ "GenMsgCycleTime" 0;
BA_DEF_DEF_ "E2EDataID" 0;
BA_DEF_DEF_ "E2EMaxDeltaCounter" 2;
BA_ "GenMsgCycleTime" BO_ 100 10;
BA_ "E2EDataID" BO_ 100 777;
SIG_VALTYPE_ 100 value : 1;
"""


def test_ieee_float_signals_not_finite_and_refused_on_encode() -> None:
    codec = codec_from(FLOAT_DBC)
    rx = codec.receiver()
    assert rx.decode(codec.encode("F32", {"value": 1.5})).signals == {"value": 1.5}
    with pytest.raises(EncodeError, match="not finite"):
        codec.encode("F32", {"value": math.nan})
    # a NaN with a valid CRC, as a faulty node would send it (cantools' range check lets NaN by)
    spec = codec.frame("F32")
    values = {"crc": 0, "counter": 1, "value": math.nan}
    values["crc"] = reference_frame_crc(spec.data_id, spec.message.encode(values), spec.crc_index)
    msg = can.Message(arbitration_id=100, is_extended_id=False, data=spec.message.encode(values))
    assert rx.decode(msg).status is Status.NOT_FINITE


@pytest.mark.parametrize(
    ("name", "signals", "match"),
    [
        ("NOPE", {}, "no frame"),
        ("POS_FB", {"pos_status": 0}, "POS_FB"),
        ("POS_FB", {"pos_status": 0, "position": 0.0, "pos_tag": 0, "extra": 1}, "POS_FB"),
        ("POS_FB", {"pos_status": 0, "position": 0.5, "pos_tag": 0}, "POS_FB"),
        ("POS_FB", {"pos_status": 0, "position": math.inf, "pos_tag": 0}, "not finite"),
        ("POS_FB", {"pos_status": 9, "position": 0.0, "pos_tag": 0}, "POS_FB"),
        ("POS_FB", {"pos_status": 0, "position": 0.0, "pos_tag": 0, "counter": 1},
         "set by the codec"),
        ("POS_FB", {"pos_status": 0, "position": "far", "pos_tag": 0}, "POS_FB"),
    ],
)
def test_encode_errors(codec: Codec, name: str, signals: dict[str, Any], match: str) -> None:
    with pytest.raises(EncodeError, match=match):
        codec.encode(name, signals)


def test_failed_encode_does_not_advance_the_counter(codec: Codec) -> None:
    with pytest.raises(EncodeError):
        codec.encode("POS_FB", {"pos_status": 0, "position": 0.5, "pos_tag": 0})
    assert codec.receiver().decode(codec.encode_position(0.0)).counter == 0


def test_saturate_clamps_finite_values_to_the_dbc_range(codec: Codec) -> None:
    msg = codec.encode("CTRL_TELEM_TRACK", {"tracking_error": 1.0, "sigma": -1e9}, saturate=True)
    signals = codec.receiver().decode(msg).signals
    assert signals["tracking_error"] == pytest.approx(0.4)
    assert signals["sigma"] == pytest.approx(-8000.0)
    with pytest.raises(EncodeError, match="not finite"):
        codec.encode("CTRL_TELEM_TRACK", {"tracking_error": math.nan, "sigma": 0.0}, saturate=True)


def test_saturate_clamps_counts_but_never_enumerations(codec: Codec) -> None:
    status = {
        "state": ControllerState.FAULT,
        "fault_code": 0,
        "overrun_count": 70000,
        "rx_error_count": -1,
    }
    signals = codec.receiver().decode(codec.encode("CTRL_STATUS", status, saturate=True)).signals
    assert (signals["overrun_count"], signals["rx_error_count"]) == (65535, 0)
    with pytest.raises(EncodeError, match="CTRL_STATUS"):
        codec.encode("CTRL_STATUS", {**status, "state": 9}, saturate=True)


@pytest.mark.parametrize(
    ("old", "new", "match"),
    [
        (
            ' SG_ crc : 0|8@1+ (1,0) [0|255] "" SERVO_VALVE,SIMULATOR,MONITOR\n',
            "",
            "VALVE_CMD: no crc",
        ),
        (
            'SG_ counter : 8|4@1+ (1,0) [0|15] "" SERVO_VALVE',
            'SG_ counter : 8|3@1+ (1,0) [0|7] "" SERVO_VALVE',
            "VALVE_CMD.counter",
        ),
        ('BA_ "E2EDataID" BO_ 16 4112;\n', "", "VALVE_CMD: no E2EDataID"),
        ('BA_ "E2EDataID" BO_ 16 4112;', 'BA_ "E2EDataID" BO_ 16 4128;', "not unique"),
        ('BA_ "GenMsgCycleTime" BO_ 16 1;\n', "", "VALVE_CMD: no GenMsgCycleTime"),
        (" SG_ position : 16|24@1- ", " SG_ position : 23|24@0- ", "POS_FB: only little-endian"),
    ],
)
def test_database_rules(old: str, new: str, match: str) -> None:
    assert old in DBC_TEXT
    with pytest.raises(DatabaseError, match=match):
        codec_from(DBC_TEXT.replace(old, new))


def test_loads_share_the_parsed_file_but_not_their_counters(tmp_path) -> None:
    a, b = Codec.load(), Codec.load()
    assert a.frames == b.frames and a.database is b.database  # parsed and checked once
    a.encode_position(0.01)
    assert a.next_counter("POS_FB") == 1 and b.next_counter("POS_FB") == 0
    copy = tmp_path / "copy.dbc"
    copy.write_text(DBC_TEXT)
    assert Codec.load(copy).database is not a.database  # another file, its own parse
    edited = DBC_TEXT.replace("BA_ \"GenMsgCycleTime\" BO_ 16 1;",
                              "BA_ \"GenMsgCycleTime\" BO_ 16 20;")
    assert edited != DBC_TEXT
    copy.write_text(edited)  # changed on disk (another size): parsed again
    assert Codec.load(copy).frame("VALVE_CMD").cycle_time == 0.02


def test_own_and_received_ids(codec: Codec) -> None:
    ids = {name: spec.frame_id for name, spec in codec.frames.items()}
    assert codec.ids_sent_by("CONTROLLER") == {
        ids[n]
        for n in (
            "VALVE_CMD",
            "SECOC_SYNC",
            "CTRL_STATUS",
            "PARAM_ACK",
            "CTRL_TELEM_TRACK",
            "CTRL_TELEM_THETA",
            "CTRL_TELEM_PHYS",
            "CTRL_TELEM_ARC",
            "CTRL_TIMING_LATE",
            "CTRL_TIMING_COMPUTE",
            "CTRL_TIMING_FB_AGE",
            "CTRL_TRANSITION",
        )
    }
    assert codec.ids_sent_by("SIMULATOR") == {
        ids[n] for n in ("POS_FB", "PRES_FB", "PRES_TANK_FB", "VALVE_FV", "SENSOR_FV",
                         "SIM_STATUS")
    }
    assert codec.ids_sent_by("OPERATOR") == {ids[n] for n in ("OPERATOR_CMD", "PARAM_SYNC",
                                                               "PARAM_SET")}
    assert codec.ids_received_by("CONTROLLER") == (codec.ids_sent_by("SIMULATOR")
                                                   | codec.ids_sent_by("OPERATOR"))
    assert codec.ids_received_by("MONITOR") == set(ids.values())


def test_two_virtual_buses_exchange_every_frame(codec: Codec) -> None:
    rng = random.Random(3)
    sent = {spec.name: sample_signals(spec, rng) for spec in codec.frames.values()}
    rx = Codec.load().receiver()
    with (
        can.Bus(interface="virtual", channel="test_codec_vbus", ignore_config=True) as a,
        can.Bus(interface="virtual", channel="test_codec_vbus", ignore_config=True) as b,
    ):
        for _ in range(3):
            for name, values in sent.items():
                a.send(codec.encode(name, values))
                msg = b.recv(1.0)
                assert msg is not None
                result = rx.decode(msg)
                assert result.status is Status.OK and result.name == name
                assert_within_resolution(codec.frame(name), values, result.signals)
        assert a.recv(0.0) is None  # the virtual bus does not echo by default
