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


def _frames(n: int, channel: str | None = None) -> list[can.Message]:
    codec = Codec.load()
    out = []
    for k in range(n):
        msg = codec.encode_valve_command(0.001 * k, fb_counter=k % 16)
        msg.timestamp, msg.channel = 1000.0 + k * 1e-3, channel
        out.append(msg)
    return out


def test_a_blf_trace_keeps_frames_from_a_channel_whose_number_does_not_fit(tmp_path) -> None:
    """python-can's BLF writer takes a channel name's trailing digits as its number: the
    demo's `rac-demo-41781` overflowed the 16-bit field and every frame after was lost."""
    path = tmp_path / "trace.blf"
    trace = CanTrace(path)
    sent = [*_frames(20, "rac-demo-41781"), *_frames(5, "can1")]
    for msg in sent:
        trace.record(msg)
    trace.close()
    got = list(can.LogReader(str(path)))
    assert len(got) == len(sent) and trace.written == len(sent) and trace.problem() is None
    assert [bytes(m.data) for m in got] == [bytes(m.data) for m in sent]
    assert got[-1].channel == 1  # a number that fits is kept
    assert sent[0].channel == "rac-demo-41781"  # the loop's frame is not changed


def test_a_frame_the_writer_refuses_is_counted_and_the_trace_goes_on(tmp_path,
                                                                      monkeypatch) -> None:
    path = tmp_path / "trace.log"
    trace = CanTrace(path)
    write = trace._logger.on_message_received
    sent = _frames(10)

    def refuse_the_fourth(msg: can.Message) -> None:
        if msg is sent[3]:
            raise OSError(28, "No space left on device")
        write(msg)

    monkeypatch.setattr(trace._logger, "on_message_received", refuse_the_fourth)
    for msg in sent:
        trace.record(msg)
    trace.close()
    assert trace.written == 9 and trace.lost == 1
    assert len(list(can.LogReader(str(path)))) == 9
    assert "1 of 10 frames not written (OSError" in (trace.problem() or "")
