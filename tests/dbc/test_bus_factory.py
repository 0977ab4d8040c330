"""bench/bus.py: buses from a plain config, clear errors, own echoes skipped (virtual bus only)."""

from __future__ import annotations

import socket
import time
from typing import Any

import can
import pytest

from bench import bus as busmod
from bench.bus import (
    DEFAULT_UDP_GROUP,
    DEFAULT_VIRTUAL_CHANNEL,
    AdaptiveSpin,
    BusConfigError,
    BusOpenError,
    drain,
    lockstep_spin,
    open_bus,
    recv_foreign,
    resolve,
)
from bench.config import BusConfig
from bench.errors import BusError, ConfigError
from dbc.codec import Codec, Status


def test_virtual_bus_from_a_mapping_ignores_canrc_and_environment(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Any
) -> None:
    (tmp_path / ".canrc").write_text("[default]\ninterface = udp_multicast\nbitrate = 125000\n")
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setenv("CAN_INTERFACE", "udp_multicast")
    monkeypatch.setenv("CAN_CHANNEL", "239.1.1.1")
    monkeypatch.setenv("CAN_CONFIG", '{"interface": "udp_multicast"}')
    with open_bus({"interface": "virtual", "channel": "t_factory"}) as bus:
        assert isinstance(bus, can.interfaces.virtual.VirtualBus)
        assert bus.channel_info.endswith("t_factory")


def test_bench_config_object_is_accepted() -> None:
    with open_bus(BusConfig(interface="virtual", channel="t_cfg", options={})) as bus:
        assert bus.channel_info.endswith("t_cfg")


def test_channel_defaults() -> None:
    assert resolve({"interface": "virtual"}).channel == DEFAULT_VIRTUAL_CHANNEL
    resolved = resolve({"interface": "udp_multicast"})
    assert resolved.channel == DEFAULT_UDP_GROUP == "239.74.163.2"
    assert resolved.bitrate == 1_000_000 and resolved.options == {}


@pytest.mark.parametrize(
    ("config", "match"),
    [
        ({"interface": "virtual", "chanel": "x"}, "unknown key"),
        ({"interface": ""}, "bus.interface"),
        ({"interface": "virtual", "bitrate": 0}, "bus.bitrate"),
        ({"interface": "virtual", "bitrate": True}, "bus.bitrate"),
        ({"interface": "virtual", "channel": 3}, "bus.channel"),
        ({"interface": "virtual", "options": {"channel": "x"}}, "set by the factory"),
        ({"interface": "virtual", "options": ["x"]}, "bus.options"),
        ({"interface": "socketcan"}, "bus.channel: required"),
        ({"interface": "udp_multicast", "channel": "rac"}, "multicast group address"),
        ({"interface": "udp_multicast", "options": {"port": "x"}}, "bus.options.port"),
    ],
)
def test_bad_config_names_the_key(config: dict[str, Any], match: str) -> None:
    with pytest.raises(BusConfigError, match=match) as info:
        open_bus(config)
    assert isinstance(info.value, ConfigError)


def test_unknown_interface_gives_bus_open_error() -> None:
    with pytest.raises(BusOpenError, match="'no_such_interface' on channel 'x'") as info:
        open_bus({"interface": "no_such_interface", "channel": "x"})
    assert isinstance(info.value, BusError)


def test_socketcan_without_kernel_support_gives_bus_open_error() -> None:
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except (OSError, AttributeError):
        pass
    else:
        pytest.skip("this kernel has SocketCAN; no missing-interface error to see")
    with pytest.raises(BusOpenError, match=r"socketcan.*can0"):
        open_bus({"interface": "socketcan", "channel": "can0"})


def test_udp_multicast_refused_when_it_could_leave_the_host(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """No socket is opened: the route check comes first (and itself sends nothing)."""
    monkeypatch.setattr(socket, "if_nameindex", lambda: [(1, "lo"), (2, "eth0")])
    monkeypatch.setattr(busmod, "multicast_source_address", lambda group, port: "192.0.2.2")

    def no_bus(**kwargs: Any) -> None:
        raise AssertionError("can.Bus must not be called")

    monkeypatch.setattr(can, "Bus", no_bus)
    with pytest.raises(BusOpenError, match="could leave this host"):
        open_bus({"interface": "udp_multicast"})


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
def fake_time(monkeypatch: pytest.MonkeyPatch) -> _FakeTime:
    clock = _FakeTime()
    monkeypatch.setattr(busmod, "time", clock)  # bench.bus's clock only
    return clock


def test_spin_returns_a_foreign_frame_that_comes_while_polling(fake_time: _FakeTime) -> None:
    own = frozenset({0x10})
    script = [None, None, _frame(0x10), None, _frame(0x21), _frame(0x22)]
    bus = _ScriptedBus(fake_time, script, step=10e-6)
    msg = recv_foreign(bus, own, 1.0, AdaptiveSpin(1e-3))  # type: ignore[arg-type]
    assert msg is not None and msg.arbitration_id == 0x21  # the own echo skipped
    assert bus.timeouts == [0.0] * 5  # polled only: no blocking receive
    assert bus.script == [script[-1]]  # the next frame stays queued


def test_spin_then_the_blocking_receive_for_the_rest_of_the_timeout(
    fake_time: _FakeTime,
) -> None:
    bus = _ScriptedBus(fake_time, [], step=100e-6)
    assert recv_foreign(bus, frozenset(), 3e-3, AdaptiveSpin(1e-3)) is None  # type: ignore[arg-type]
    polls = [t for t in bus.timeouts if t == 0.0]
    assert len(polls) == 10 and len(bus.timeouts) == 11  # 1 ms of polls, then one block
    assert bus.timeouts[-1] == pytest.approx(2e-3)  # what the spin left of the 3 ms


def test_spin_blocks_after_it_when_a_frame_comes_later(fake_time: _FakeTime) -> None:
    bus = _ScriptedBus(fake_time, [None] * 5 + [_frame(0x21)], step=200e-6)
    msg = recv_foreign(bus, frozenset(), None, AdaptiveSpin(1e-3))  # type: ignore[arg-type]
    assert msg is not None and msg.arbitration_id == 0x21
    assert bus.timeouts == [0.0] * 5 + [None]  # no timeout: the block waits as long as it takes


def test_spin_is_capped_by_the_timeout(fake_time: _FakeTime) -> None:
    bus = _ScriptedBus(fake_time, [], step=100e-6)
    assert recv_foreign(bus, frozenset(), 5e-4, AdaptiveSpin(0.1)) is None  # type: ignore[arg-type]
    assert bus.timeouts == [0.0] * 5  # 0.5 ms of polls, nothing left to block for
    bus = _ScriptedBus(fake_time, [], step=100e-6)
    assert recv_foreign(bus, frozenset(), 0.0, AdaptiveSpin(0.1)) is None  # type: ignore[arg-type]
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


def test_adaptive_spin_backs_off_while_spins_miss_and_comes_back_when_they_catch() -> None:
    spin = AdaptiveSpin(2e-3)
    assert spin.budget() == 2e-3
    skipped = []
    for _ in range(12):  # every spin runs out: skip 1, 2, 4, ... receives, at most 1024
        spin.record(False)
        n = 0
        while spin.budget() == 0.0:
            n += 1
        skipped.append(n)
    assert skipped == [1, 2, 4, 8, 16, 32, 64, 128, 256, 512, 1024, 1024]
    assert spin.misses == 12 and spin.hits == 0
    for _ in range(11):  # the probes catch their frames: the back-off halves each time
        spin.record(True)
    assert spin.backoff == 0 and spin.hits == 11
    assert [spin.budget() for _ in range(3)] == [2e-3] * 3  # spinning on every receive
    spin.record(False)  # one slow answer (a GC pause, a slow tick): one receive skipped
    assert [spin.budget() for _ in range(2)] == [0.0, 2e-3]
    with pytest.raises(ValueError, match="spin_s"):
        AdaptiveSpin(-1.0)


def test_recv_foreign_tells_the_adaptive_spin_what_its_spin_did(fake_time: _FakeTime) -> None:
    spin = AdaptiveSpin(1e-3)
    bus = _ScriptedBus(fake_time, [None, _frame(0x21)], step=100e-6)
    assert recv_foreign(bus, frozenset(), 1.0, spin) is not None  # type: ignore[arg-type]
    assert (spin.hits, spin.misses) == (1, 0)
    bus = _ScriptedBus(fake_time, [None] * 10 + [_frame(0x21)], step=100e-6)  # 1 ms of polls
    msg = recv_foreign(bus, frozenset(), 1.0, spin)  # type: ignore[arg-type]
    assert msg is not None and (spin.hits, spin.misses) == (1, 1)  # caught by the block
    bus = _ScriptedBus(fake_time, [_frame(0x21)], step=100e-6)
    assert recv_foreign(bus, frozenset(), 1.0, spin) is not None  # type: ignore[arg-type]
    assert bus.timeouts == [pytest.approx(1.0)]  # backed off: no polling, straight to the block


@pytest.mark.parametrize(("cpus", "spin"), [({0}, 2e-3), (set(range(64)), 0.0)])
def test_a_lockstep_node_spins_only_when_pinned(monkeypatch, cpus, spin) -> None:
    monkeypatch.setattr(busmod.os, "sched_getaffinity", lambda pid: cpus)
    monkeypatch.setattr(busmod.os, "cpu_count", lambda: 64)
    assert lockstep_spin(2e-3).spin_s == spin
