"""canbus.receive: own echoes skipped, the spin before the blocking receive (virtual bus)."""

from __future__ import annotations

import time

import can
import pytest

from canbus.factory import open_bus
from canbus.receive import drain, recv_foreign
from canbus.spin import AdaptiveSpin
from dbc.codec import Codec
from dbc.enums import Status


def test_echoed_own_frames_are_skipped_without_ending_the_drain() -> None:
    codec = Codec.load()
    own = codec.ids_sent_by("CONTROLLER")
    cfg = {"channel": "t_echo", "options": {"receive_own_messages": True}}
    with (
        open_bus({"interface": "virtual", **cfg}) as ctrl,
        open_bus({"interface": "virtual", "channel": "t_echo"}) as sim,
    ):
        ctrl.send(codec.encode_valve_command(1.0))  # echoed back to ctrl
        sim.send(codec.encode_position(0.01))
        ctrl.send(codec.encode_valve_command(2.0))
        sim.send(codec.encode_position(0.02))
        time.sleep(0.01)
        frames = drain(ctrl, own)
        assert [f.arbitration_id for f in frames] == [codec.frame("POS_FB").frame_id] * 2
        rx = codec.receiver()
        assert [rx.decode(f).status for f in frames] == [Status.OK, Status.OK]
        assert drain(ctrl, own) == []
        ctrl.send(codec.encode_valve_command(3.0))
        t0 = time.monotonic()
        assert recv_foreign(ctrl, own, 0.05) is None  # only its own echo arrived
        assert time.monotonic() - t0 >= 0.04


def test_recv_foreign_returns_the_next_foreign_frame() -> None:
    with (
        open_bus({"interface": "virtual", "channel": "t_next"}) as a,
        open_bus({"interface": "virtual", "channel": "t_next"}) as b,
    ):
        a.send(can.Message(arbitration_id=0x123, is_extended_id=False, data=b"\x01"))
        msg = recv_foreign(b, frozenset({0x10}), 1.0)
        assert msg is not None and msg.arbitration_id == 0x123


class _ScriptedBus:
    """recv() from a script of frames (None: nothing queued yet), on a fake clock that each
    call moves by ``step`` [s]; every timeout asked for is recorded."""

    def __init__(self, clock: _FakeTime, script: list[can.Message | None], step: float) -> None:
        self.clock, self.script, self.step = clock, list(script), step
        self.timeouts: list[float | None] = []

    def recv(self, timeout: float | None = None) -> can.Message | None:
        self.timeouts.append(timeout)
        self.clock.now += self.step if timeout == 0.0 else (timeout or 0.0)
        return self.script.pop(0) if self.script else None


class _FakeTime:
    def __init__(self) -> None:
        self.now = 100.0

    def monotonic(self) -> float:
        return self.now


def _frame(can_id: int) -> can.Message:
    return can.Message(arbitration_id=can_id, is_extended_id=False, data=b"\x00")


@pytest.fixture
def fake_time() -> _FakeTime:
    return _FakeTime()  # recv_foreign's clock (now=fake_time.monotonic)


def test_spin_returns_a_foreign_frame_that_comes_while_polling(fake_time: _FakeTime) -> None:
    own = frozenset({0x10})
    script = [None, None, _frame(0x10), None, _frame(0x21), _frame(0x22)]
    bus = _ScriptedBus(fake_time, script, step=10e-6)
    msg = recv_foreign(bus, own, 1.0, AdaptiveSpin(1e-3),  # type: ignore[arg-type]
        now=fake_time.monotonic)
    assert msg is not None and msg.arbitration_id == 0x21  # the own echo skipped
    assert bus.timeouts == [0.0] * 5  # polled only: no blocking receive
    assert bus.script == [script[-1]]  # the next frame stays queued


def test_spin_then_the_blocking_receive_for_the_rest_of_the_timeout(
    fake_time: _FakeTime,
) -> None:
    bus = _ScriptedBus(fake_time, [], step=100e-6)
    assert recv_foreign(bus, frozenset(), 3e-3, AdaptiveSpin(1e-3),  # type: ignore[arg-type]
                        now=fake_time.monotonic) is None
    polls = [t for t in bus.timeouts if t == 0.0]
    assert len(polls) == 10 and len(bus.timeouts) == 11  # 1 ms of polls, then one block
    assert bus.timeouts[-1] == pytest.approx(2e-3)  # what the spin left of the 3 ms


def test_spin_blocks_after_it_when_a_frame_comes_later(fake_time: _FakeTime) -> None:
    bus = _ScriptedBus(fake_time, [None] * 5 + [_frame(0x21)], step=200e-6)
    msg = recv_foreign(bus, frozenset(), None, AdaptiveSpin(1e-3),  # type: ignore[arg-type]
        now=fake_time.monotonic)
    assert msg is not None and msg.arbitration_id == 0x21
    assert bus.timeouts == [0.0] * 5 + [None]  # no timeout: the block waits as long as it takes


def test_spin_is_capped_by_the_timeout(fake_time: _FakeTime) -> None:
    bus = _ScriptedBus(fake_time, [], step=100e-6)
    assert recv_foreign(bus, frozenset(), 5e-4, AdaptiveSpin(0.1),  # type: ignore[arg-type]
        now=fake_time.monotonic) is None
    assert bus.timeouts == [0.0] * 5  # 0.5 ms of polls, nothing left to block for
    bus = _ScriptedBus(fake_time, [], step=100e-6)
    assert recv_foreign(bus, frozenset(), 0.0, AdaptiveSpin(0.1),  # type: ignore[arg-type]
        now=fake_time.monotonic) is None
    assert bus.timeouts == [0.0]  # timeout 0: one look, as without the spin


def test_spin_on_a_real_bus_takes_a_frame_queued_before_and_skips_own_echoes() -> None:
    cfg = {"channel": "t_spin", "options": {"receive_own_messages": True}}
    with (
        open_bus({"interface": "virtual", **cfg}) as a,
        open_bus({"interface": "virtual", "channel": "t_spin"}) as b,
    ):
        a.send(_frame(0x10))  # echoed back to a: its own
        b.send(_frame(0x21))
        msg = recv_foreign(a, frozenset({0x10}), 1.0, AdaptiveSpin(0.01))
        assert msg is not None and msg.arbitration_id == 0x21
        a.send(_frame(0x10))
        assert recv_foreign(a, frozenset({0x10}), 0.02, AdaptiveSpin(0.005)) is None


def test_recv_foreign_tells_the_adaptive_spin_what_its_spin_did(fake_time: _FakeTime) -> None:
    spin = AdaptiveSpin(1e-3)
    bus = _ScriptedBus(fake_time, [None, _frame(0x21)], step=100e-6)
    assert recv_foreign(bus, frozenset(), 1.0, spin,  # type: ignore[arg-type]
        now=fake_time.monotonic) is not None
    assert (spin.hits, spin.misses) == (1, 0)
    bus = _ScriptedBus(fake_time, [None] * 10 + [_frame(0x21)], step=100e-6)  # 1 ms of polls
    msg = recv_foreign(bus, frozenset(), 1.0, spin,  # type: ignore[arg-type]
        now=fake_time.monotonic)
    assert msg is not None and (spin.hits, spin.misses) == (1, 1)  # caught by the block
    bus = _ScriptedBus(fake_time, [_frame(0x21)], step=100e-6)
    assert recv_foreign(bus, frozenset(), 1.0, spin,  # type: ignore[arg-type]
        now=fake_time.monotonic) is not None
    assert bus.timeouts == [pytest.approx(1.0)]  # backed off: no polling, straight to the block
