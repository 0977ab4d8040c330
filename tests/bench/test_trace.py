"""The raw CAN trace: frames recorded off the hot path, readable with python-can."""

import can
import pytest

from bench.trace import CanTrace
from dbc.codec import Codec


@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf"])
def test_trace_round_trip(tmp_path, suffix) -> None:
    codec = Codec.load()
    path = tmp_path / f"trace{suffix}"
    trace = CanTrace(path)
    sent = [codec.encode_valve_command(0.001 * k, fb_counter=k % 16) for k in range(50)]
    for k, msg in enumerate(sent):
        msg.timestamp = 1000.0 + k * 1e-3
        trace.record(msg)
    trace.close()
    got = list(can.LogReader(str(path)))
    assert [m.arbitration_id for m in got] == [m.arbitration_id for m in sent]
    assert [bytes(m.data) for m in got] == [bytes(m.data) for m in sent]


def test_unknown_format_is_refused(tmp_path) -> None:
    with pytest.raises(ValueError, match="trace file"):
        CanTrace(tmp_path / "trace.txt")
