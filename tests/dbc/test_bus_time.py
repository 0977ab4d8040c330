"""The loop frames' bus times (dbc.bus_time) against docs/can.md's frame lengths."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from dbc.bus_time import bits, frame_time, loop_bus_times
from dbc.codec import Codec

CAN_MD = Path(__file__).resolve().parents[2] / "docs" / "can.md"


def doc_worst_bits() -> dict[str, tuple[int, int]]:
    """Frame -> (DLC, worst-case bits) from the bus-load table of docs/can.md."""
    rows = re.findall(r"^\| 0x[0-9A-F]{3} \| (\w+) \| (\d) \| [\d.]+ ms \| (\d+) \|",
                      CAN_MD.read_text(encoding="utf-8"), re.M)
    return {name: (int(dlc), int(n)) for name, dlc, n in rows}


def test_worst_case_frame_times_are_the_bits_of_docs_can_md() -> None:
    codec = Codec.load()
    table = doc_worst_bits()
    assert set(table) == set(codec.frames)
    for name, (dlc, n) in table.items():
        spec = codec.frame(name)
        assert spec.length == dlc
        assert frame_time(spec, 1e6, "worst") == pytest.approx(n * 1e-6, abs=1e-15), name
        assert frame_time(spec, 500e3, "worst") == pytest.approx(2 * n * 1e-6, abs=1e-15)


def test_nominal_frames_carry_no_stuff_bits() -> None:
    # 8 bytes: 111 bits unstuffed, 135 at worst (docs/can.md "Worst-case frame length")
    assert bits(8, "nominal") == 111 and bits(8, "worst") == 135
    for dlc in range(9):
        stuff = bits(dlc, "worst") - bits(dlc, "nominal")
        assert stuff == (34 + 8 * dlc - 1) // 4
    with pytest.raises(ValueError, match="stuffing"):
        bits(8, "typical")


def test_the_loop_frames_in_arbitration_order() -> None:
    codec = Codec.load()
    worst = loop_bus_times(codec, 1e-3, 1e6, "worst")
    assert worst.feedback == ("POS_FB", "PRES_FB")  # 0x020 wins over 0x021
    assert worst.command == ("VALVE_CMD",)
    table = doc_worst_bits()
    assert worst.feedback_s == pytest.approx((table["POS_FB"][1] + table["PRES_FB"][1]) * 1e-6)
    assert worst.command_s == pytest.approx(table["VALVE_CMD"][1] * 1e-6)
    nominal = loop_bus_times(codec, 1e-3, 1e6, "nominal")
    assert nominal.feedback_s == pytest.approx((111 + 111) * 1e-6)  # POS_FB: 8 bytes, tagged
    assert nominal.command_s == pytest.approx(111e-6)
