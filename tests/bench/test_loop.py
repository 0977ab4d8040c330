"""bench.loop: the controller node's detections and safe stops, in virtual time.

The real loop (``ControllerNode``) runs on python-can's in-process ``virtual`` bus against a
scripted feedback sender built on the codec, with a third bus object recording every frame.
"""

from __future__ import annotations

import math
import uuid
from typing import Any

import can
import pytest

from bench.cli.run import EXIT_FAULT, EXIT_OK, EXIT_SAFE, exit_code
from bench.config import load_config
from bench.logfile import read_csv
from bench.loop import ControllerNode, LoopOptions
from canbus.clock import VirtualClock
from dbc.codec import Codec
from dbc.enums import ControllerState, FaultCode
from tests.support.signed_sensors import SignedSensors

S, F = ControllerState, FaultCode
P1, P2, PS = 35e5, 35e5, 70e5


class Sender:
    """Scripted sensors: PRES_FB and POS_FB each tick, signed (called as the loop's peer) until
    ``stop_after`` samples; ``corrupt`` flips a CRC bit in frames from that sample on. The
    position creeps 1 um a sample: a position that never changes while the valve is driven is
    a frozen sensor to the supervisor (docs/safety.md)."""

    def __init__(self, channel: str, stop_after: int, corrupt: int | None = None) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
        self.sensors = SignedSensors(self.bus, load_config().secoc.key_bytes)  # as the simulator
        self.stop_after, self.corrupt = stop_after, corrupt
        self.sent = 0
        self.node: ControllerNode | None = None
        self.last_tick = -1  # the loop's tick count when the last sample went out
        self.first_bad_tick = -1  # ... when the first corrupted one did

    def __call__(self, now: float) -> None:
        if self.sent >= self.stop_after:
            return
        y = 1e-3 + 1e-6 * self.sent
        frames = self.sensors.sample(y, P1, P2, PS)
        for i, msg in enumerate(frames):
            if self.corrupt is not None and self.sent >= self.corrupt and i >= len(frames) - 2:
                msg.data[0] ^= 0x01
                if self.first_bad_tick < 0:
                    assert self.node is not None
                    self.first_bad_tick = self.node.result.ticks
            self.bus.send(msg)
        self.sent += 1
        assert self.node is not None
        self.last_tick = self.node.result.ticks


class FailingBus(can.BusABC):
    """Wraps a bus; send() raises CanOperationError (bus-off) once ``fail`` is set."""

    def __init__(self, inner: can.BusABC) -> None:
        self.inner, self.fail = inner, False
        super().__init__(channel=None)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.fail:
            raise can.CanOperationError("bus-off")
        self.inner.send(msg, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.inner.recv(timeout), False

    def shutdown(self) -> None:
        self.inner.shutdown()
        super().shutdown()


def run_node(tmp_path, sender_kw: dict, duration: float = 0.3, wrap=None) -> dict[str, Any]:
    channel = f"test-sup-{uuid.uuid4().hex[:8]}"
    sender = Sender(channel, **sender_kw)
    monitor = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    ctl = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    bus = wrap(ctl) if wrap else ctl
    vc = VirtualClock()
    cfg = load_config()
    opts = LoopOptions(duration_s=duration, controller="pid", gain_set="control",
                       sync_to_feedback=False, spin_s=0.0)
    events: list[str] = []
    node = ControllerNode(bus, cfg, opts, tmp_path / "run", clock=vc, sleep=vc.sleep,
                          peer=sender, event=events.append)
    sender.node = node
    try:
        if wrap:
            def peer(now: float) -> None:
                sender(now)
                bus.fail = node.result.ticks >= 50
            node.peer = peer
        result = node.run()
        codec = Codec.load()
        rx = codec.receiver()
        cmds = []
        status = []
        while (msg := monitor.recv(0.0)) is not None:
            r = rx.decode(msg)
            if r.name == "VALVE_CMD":
                cmds.append(r)
            elif r.name == "CTRL_STATUS":
                status.append(r)
    finally:
        for b in (sender.bus, monitor, bus):
            b.shutdown()
    return {"node": node, "result": result, "sender": sender, "cmds": cmds, "status": status,
            "events": events, "log": read_csv(tmp_path / "run" / "log.csv")}


def test_feedback_stopping_mid_run_gives_safe_within_the_bound_and_the_loop_runs_on(tmp_path):
    out = run_node(tmp_path, {"stop_after": 100})
    node, result, log = out["node"], out["result"], out["log"]
    assert result.ticks == 300 == len(log)  # stayed up to the end, every tick logged
    sup = node.sup
    assert sup.state is S.SAFE and sup.fault is F.RX_TIMEOUT
    safe = next(tr for tr in sup.transitions if tr.to is S.SAFE)
    last = out["sender"].last_tick  # the tick that drained the last sample
    assert 0 < safe.tick - last <= sup.cfg.stale_ticks
    assert list(log["state"][: last + 1]) == [float(S.RUNNING)] * (last + 1)
    assert set(log["state"][safe.tick:]) == {float(S.SAFE)}
    assert set(log["fault"][safe.tick:]) == {float(F.RX_TIMEOUT)}
    assert set(log["u"][safe.tick:]) == {0.0}
    cmds = out["cmds"]  # one per tick, then the final one
    assert len(cmds) == 301 and all(r.ok for r in cmds)
    assert all(r.signals["enable"] == 1 for r in cmds[: safe.tick])
    assert all(r.signals["enable"] == 0 and r.signals["command"] == 0.0
               for r in cmds[safe.tick:])
    states = [r.signals["state"] for r in out["status"]]
    assert states[-1] == S.SAFE and out["status"][-1].signals["fault_code"] == F.RX_TIMEOUT
    assert any("RUNNING -> SAFE [RX_TIMEOUT]" in e for e in out["events"])
    assert exit_code(node) == EXIT_SAFE


def test_a_completed_run_ends_safe_with_exit_code_0(tmp_path) -> None:
    out = run_node(tmp_path, {"stop_after": 10**6}, duration=0.1)
    sup = out["node"].sup
    assert sup.state is S.SAFE and sup.fault is F.NONE and exit_code(out["node"]) == EXIT_OK
    assert [tr.to for tr in sup.transitions][-2:] == [S.STOPPING, S.SAFE]
    assert out["cmds"][-1].signals["enable"] == 0 and out["cmds"][-2].signals["enable"] == 1


def test_corrupted_frames_latch_e2e_fault_within_the_burst(tmp_path) -> None:
    out = run_node(tmp_path, {"stop_after": 10**6, "corrupt": 50})
    node, log = out["node"], out["log"]
    assert node.sup.state is S.FAULT and node.sup.fault is F.E2E_ERROR
    k = next(tr.tick for tr in node.sup.transitions if tr.to is S.FAULT)
    # two bad frames a tick: the burst is complete within ceil(burst / 2) ticks of the first
    first = out["sender"].first_bad_tick
    assert 0 < k - first <= math.ceil(node.sup.cfg.e2e_burst / 2)
    assert len(log) == 300 and set(log["u"][k:]) == {0.0}
    assert all(r.signals["enable"] == 0 for r in out["cmds"][k:])
    assert exit_code(node) == EXIT_FAULT


def test_a_can_error_on_send_is_a_fault_not_a_crash(tmp_path) -> None:
    out = run_node(tmp_path, {"stop_after": 10**6}, wrap=FailingBus)
    node = out["node"]
    assert out["result"].ticks == 300 == len(out["log"])
    assert node.sup.state is S.FAULT and node.sup.fault is F.INTERNAL
    assert "bus-off" in node.sup.message and node.result.tx_errors > 0
    k = next(tr.tick for tr in node.sup.transitions if tr.to is S.FAULT)
    assert k <= 51  # the failing send is on tick 50: FAULT at the next tick
    assert exit_code(node) == EXIT_FAULT


class DownBus(FailingBus):
    """recv() raises OSError (the interface went down) once ``fail`` is set; send works."""

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.inner.send(msg, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self.fail:
            raise OSError(100, "Network is down")
        return self.inner.recv(timeout), False


def test_the_interface_going_down_on_receive_is_a_fault_not_a_crash(tmp_path) -> None:
    out = run_node(tmp_path, {"stop_after": 10**6}, wrap=DownBus)
    node = out["node"]
    assert out["result"].ticks == 300 == len(out["log"])
    assert node.sup.state is S.FAULT and node.sup.fault is F.INTERNAL
    assert "receive" in node.sup.message and "Network is down" in node.sup.message
    k = next(tr.tick for tr in node.sup.transitions if tr.to is S.FAULT)
    assert k <= 51
    assert all(r.signals["enable"] == 0 and r.signals["command"] == 0.0 for r in out["cmds"][k:])


def test_ctrl_c_in_the_loop_stops_safely_with_a_complete_log(tmp_path) -> None:
    channel = f"test-sup-{uuid.uuid4().hex[:8]}"
    sender = Sender(channel, stop_after=10**6)
    monitor = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    ctl = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    vc = VirtualClock()

    def sleep(s: float) -> None:
        vc.sleep(s)
        if node.result.ticks == 123:
            raise KeyboardInterrupt

    opts = LoopOptions(duration_s=1.0, controller="pid", gain_set="control",
                       sync_to_feedback=False, spin_s=0.0)
    node = ControllerNode(ctl, load_config(), opts, tmp_path / "run", clock=vc, sleep=sleep,
                          peer=sender)
    sender.node = node
    try:
        with pytest.raises(KeyboardInterrupt):
            node.run()
        rx = Codec.load().receiver()
        frames = [rx.decode(m) for m in iter(lambda: monitor.recv(0.0), None)]
    finally:
        for b in (sender.bus, monitor, ctl):
            b.shutdown()
    assert node.result.ticks == 123 == len(read_csv(tmp_path / "run" / "log.csv"))
    assert node.sup.state is S.SAFE and node.sup.fault is F.OPERATOR_STOP
    cmds = [r for r in frames if r.name == "VALVE_CMD"]
    assert len(cmds) == 124 and cmds[-1].signals["enable"] == 0
    assert cmds[-1].signals["command"] == 0.0 and cmds[-2].signals["enable"] == 1
    last = [r for r in frames if r.name == "CTRL_STATUS"][-1]
    assert last.signals["state"] == S.SAFE and last.signals["fault_code"] == F.OPERATOR_STOP


def test_an_exception_in_the_control_step_is_an_internal_fault(tmp_path, monkeypatch) -> None:
    from bench import loop

    calls = 0
    real = loop.ControlStep

    class Flaky:
        """The real step, raising on its 40th call (a wrapper: a compiled class takes no patch)."""

        def __init__(self, *a: Any, **kw: Any) -> None:
            self._step = real(*a, **kw)

        def __getattr__(self, name: str) -> Any:
            return getattr(self._step, name)

        def __call__(self, *a: Any, **kw: Any) -> float:
            nonlocal calls
            calls += 1
            if calls == 40:
                raise ZeroDivisionError("boom")
            return self._step(*a, **kw)

    monkeypatch.setattr(loop, "ControlStep", Flaky)
    out = run_node(tmp_path, {"stop_after": 10**6})
    node = out["node"]
    assert node.sup.state is S.FAULT and node.sup.fault is F.INTERNAL and "boom" in node.sup.message
    assert out["result"].reason.startswith("internal error") and len(out["log"]) == 39
    assert out["cmds"][-1].signals["enable"] == 0 and out["cmds"][-1].signals["command"] == 0.0
    assert exit_code(node) == EXIT_FAULT


class FailsWhenClosing(FailingBus):
    """send() raises only while the node shuts down: the final safe command cannot go out."""

    node: ControllerNode | None = None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.node is not None and self.node.closing:
            raise can.CanOperationError("bus-off")
        self.inner.send(msg, timeout)


def test_a_final_safe_command_that_cannot_be_sent_is_a_fault(tmp_path) -> None:
    channel = f"test-sup-{uuid.uuid4().hex[:8]}"
    sender = Sender(channel, stop_after=10**6)
    bus = FailsWhenClosing(can.Bus(interface="virtual", channel=channel, ignore_config=True))
    vc = VirtualClock()
    opts = LoopOptions(duration_s=0.1, controller="pid", gain_set="control",
                       sync_to_feedback=False, spin_s=0.0)
    events: list[str] = []
    node = ControllerNode(bus, load_config(), opts, tmp_path / "run", clock=vc, sleep=vc.sleep,
                          peer=sender, event=events.append)
    sender.node = bus.node = node
    try:
        node.run()
    finally:
        sender.bus.shutdown()
        bus.shutdown()
    assert node.sup.state is S.FAULT and node.sup.fault is F.INTERNAL
    assert "final safe command not sent" in node.sup.message
    assert node.result.tx_errors >= node.final_send_tries
    assert exit_code(node) == EXIT_FAULT


def test_sample_offset_reads_which_sample_is_in_from_its_age() -> None:
    """Locked, the tick's own sample arrives 0.3 ms before its grid instant."""
    from bench.phase_lock import sample_offset

    dt, offset = 1e-3, 0.3e-3
    assert sample_offset(0.3e-3, 0.0, dt, offset) == 0  # on time
    assert sample_offset(0.35e-3, 0.05e-3, dt, offset) == 0  # drained a little after waking
    assert sample_offset(0.14e-3, 0.71e-3, dt, offset) == 1  # woke late: the next one is in
    assert sample_offset(1.16e-3, 0.07e-3, dt, offset) == -1  # a period older
    assert sample_offset(float("nan"), 0.0, dt, offset) == 0  # no timestamp
