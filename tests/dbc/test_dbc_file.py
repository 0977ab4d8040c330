"""The DBC itself: strict load, E2E layout, priorities, resolutions, documentation, enums."""

from __future__ import annotations

import itertools

import cantools
import pytest

from dbc.codec import DEFAULT_DBC, Codec
from dbc.enums import ENUM_SIGNALS

DB = cantools.database.load_file(str(DEFAULT_DBC), database_format="dbc", strict=True)
MESSAGES = sorted(DB.messages, key=lambda m: m.frame_id)
PRIORITY_GROUPS = (  # highest priority first
    ("VALVE_CMD",),
    ("POS_FB", "PRES_FB", "PRES_TANK_FB"),
    ("OPERATOR_CMD",),  # below the 1 kHz control frames, above status and telemetry
    ("SECOC_SYNC", "VALVE_FV"),  # 100 ms, below an operator STOP, above status and telemetry
    ("PARAM_SYNC", "PARAM_SET"),  # on demand, below the valve's sync, above status
    ("SENSOR_FV",),  # 100 ms: the sensor's freshness, below the parameter frames, above status
    ("CTRL_STATUS", "SIM_STATUS", "PARAM_ACK"),
    ("CTRL_TELEM_TRACK", "CTRL_TELEM_THETA", "CTRL_TELEM_PHYS", "CTRL_TELEM_ARC"),
    # the loop's timing and transitions for a listener (the panel): the lowest priority
    ("CTRL_TIMING_LATE", "CTRL_TIMING_COMPUTE", "CTRL_TIMING_FB_AGE", "CTRL_TRANSITION"),
)


def _signal(frame: str, name: str) -> cantools.database.can.Signal:
    return DB.get_message_by_name(frame).get_signal_by_name(name)


def _raw_range(signal: cantools.database.can.Signal) -> tuple[float, float]:
    """Physical range the signal's bits can hold."""
    if signal.is_signed:
        lo, hi = -(2 ** (signal.length - 1)), 2 ** (signal.length - 1) - 1
    else:
        lo, hi = 0, 2**signal.length - 1
    a = lo * signal.conversion.scale + signal.conversion.offset
    b = hi * signal.conversion.scale + signal.conversion.offset
    return min(a, b), max(a, b)


def test_loads_strictly_and_the_codec_accepts_it() -> None:
    assert {m.name for m in MESSAGES} == {n for group in PRIORITY_GROUPS for n in group}
    Codec(DB)


def test_every_frame_is_classic_cyclic_and_e2e_protected() -> None:
    data_ids = []
    for m in MESSAGES:
        assert not m.is_extended_frame and not m.is_fd and m.length <= 8, m.name
        assert m.cycle_time and m.cycle_time > 0, m.name
        crc, counter = m.get_signal_by_name("crc"), m.get_signal_by_name("counter")
        assert (crc.start, crc.length, crc.byte_order) == (0, 8, "little_endian"), m.name
        assert (counter.start, counter.length, counter.byte_order) == (8, 4, "little_endian")
        data_ids.append(m.dbc.attributes["E2EDataID"].value)
    assert len(set(data_ids)) == len(data_ids)


def test_ids_are_ordered_by_priority() -> None:
    ids = [[DB.get_message_by_name(n).frame_id for n in group] for group in PRIORITY_GROUPS]
    for higher, lower in itertools.pairwise(ids):
        assert max(higher) < min(lower)
    feedback = [DB.get_message_by_name(n) for n in PRIORITY_GROUPS[1]]
    assert [m.frame_id for m in sorted(feedback, key=lambda m: (m.cycle_time, m.frame_id))] == [
        m.frame_id for m in feedback
    ]  # faster feedback first


@pytest.mark.parametrize(
    ("frame", "name", "resolution", "lo", "hi", "unit"),
    [
        ("POS_FB", "position", 1e-6, -0.2, 0.2, "m"),
        ("PRES_FB", "p1", 1e3, 0.0, 400e5, "Pa"),
        ("PRES_FB", "p2", 1e3, 0.0, 400e5, "Pa"),
        ("PRES_FB", "ps", 1e3, 0.0, 400e5, "Pa"),
        ("PRES_TANK_FB", "pt", 1e3, 0.0, 400e5, "Pa"),
        ("VALVE_CMD", "command", 1e-3, -10.0, 10.0, "V"),
        ("CTRL_TELEM_TRACK", "tracking_error", 1e-6, -0.33, 0.33, "m"),
    ],
)
def test_resolution_and_range_meet_the_requirements(
    frame: str, name: str, resolution: float, lo: float, hi: float, unit: str
) -> None:
    s = _signal(frame, name)
    assert s.unit == unit
    assert abs(s.conversion.scale) <= resolution
    assert s.minimum <= lo and s.maximum >= hi  # the DBC range covers the requirement
    raw_lo, raw_hi = _raw_range(s)
    assert raw_lo <= s.minimum and raw_hi >= s.maximum  # and the bits can hold the DBC range


def test_every_signal_and_frame_is_documented() -> None:
    for m in MESSAGES:
        assert m.comment, m.name
        for s in m.signals:
            assert s.comment, f"{m.name}.{s.name}"
            assert s.minimum is not None and s.maximum is not None, f"{m.name}.{s.name}"
            raw_lo, raw_hi = _raw_range(s)
            assert raw_lo <= s.minimum + 1e-12 and raw_hi >= s.maximum - 1e-12, s.name
            if s.conversion.scale != 1 or s.conversion.offset != 0:
                assert s.unit, f"{m.name}.{s.name}"


def test_state_table_is_the_supervisor_states() -> None:
    choices = _signal("CTRL_STATUS", "state").choices
    assert {int(k): str(v) for k, v in choices.items()} == {
        0: "INIT",
        1: "READY",
        2: "ARMED",
        3: "RUNNING",
        4: "STOPPING",
        5: "SAFE",
        6: "FAULT",
    }


@pytest.mark.parametrize(("frame", "name", "enum"), ENUM_SIGNALS)
def test_python_enums_mirror_the_val_tables(frame: str, name: str, enum: type) -> None:
    choices = _signal(frame, name).choices
    assert {int(k): str(v) for k, v in choices.items()} == {e.value: e.name for e in enum}


def test_senders_and_receivers_are_declared_nodes() -> None:
    nodes = {n.name for n in DB.nodes}
    for m in MESSAGES:
        assert set(m.senders) <= nodes and m.senders, m.name
        assert m.receivers <= nodes and m.receivers, m.name
