"""Authenticated feedback in the controller loop (issue 12, item 10): a replay of recorded
feedback, or a forged POS_FB, drives nothing.

The real loop (``ControllerNode``, SecOC on with the default key) runs in virtual time on the
`virtual` bus against scripted sensors that sign as the simulator does
(``dbc.feedback_auth.FeedbackSigner``, the challenge from the controller's SECOC_SYNC), or
against a replay of frames recorded in an earlier run, as ``python -m can.player`` would send
them.
"""

from __future__ import annotations

import math
import uuid
from collections.abc import Callable

import can
import pytest

from bench.config import load_config
from bench.errors import BenchError
from bench.logfile import read_csv
from bench.loop import ControllerNode, LoopOptions
from canbus.clock import VirtualClock
from dbc.codec import Codec
from dbc.enums import ControllerState, FaultCode
from dbc.feedback_auth import FeedbackSigner
from tests.support.signed_sensors import SignedSensors

S, F = ControllerState, FaultCode
KEY = load_config().secoc.key_bytes
OTHER_KEY = bytes(range(16))
RECORDED_IDS = frozenset({0x020, 0x021, 0x082, 0x0A0})  # POS_FB, PRES_FB, VALVE_FV, SENSOR_FV


class Sensors:
    """POS_FB and PRES_FB each ms of the loop's clock (the loop's peer), signed over the
    controller's session (``tests.support.signed_sensors``). ``forge(sample)`` -> a position
    for a forged POS_FB (another key, the genuine counter) sent just before that sample's
    genuine one. Called again at the same time (the loop waiting for its first feedback), it
    moves the virtual clock on a tick."""

    def __init__(self, channel: str, clock: VirtualClock, offset: float = 0.0,
                 forge: Callable[[int], float | None] | None = None,
                 stop_after: int | None = None) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
        self.signed = SignedSensors(self.bus, KEY)
        self.rogue = Codec.load()
        self.rogue_signer = FeedbackSigner(OTHER_KEY, self.rogue)
        self.clock, self.offset, self.forge, self.stop_after = clock, offset, forge, stop_after
        self.sent = 0
        self.positions: list[float] = []
        self.last = -math.inf
        self.node: ControllerNode | None = None
        self.last_tick = -1  # the loop's tick count when the last genuine sample went out

    def __call__(self, now: float) -> None:
        if now <= self.last:
            self.clock.advance(1e-3)
        self.last = self.clock()
        if self.stop_after is not None and self.sent >= self.stop_after:
            return
        y = self.offset + 1e-3 + 1e-6 * self.sent
        frames = self.signed.sample(y, 35e5, 35e5, 70e5)
        forged = self.forge(self.sent) if self.forge is not None else None
        if forged is not None:
            codec, pres = self.signed.codec, frames[-2]
            self.rogue.set_next_counter("POS_FB", (codec.next_counter("POS_FB") - 1) & 15)
            self.rogue_signer.challenge(self.signed.signer.challenge_high)
            frames.insert(-1, self.signed.pos_fb(forged, pres, self.rogue, self.rogue_signer))
        for msg in frames:
            self.bus.send(msg)
        self.positions.append(y)
        self.sent += 1
        if self.node is not None:
            self.last_tick = self.node.result.ticks


class Replay:
    """Recorded frames sent again in their order, one sample (up to its POS_FB) per ms of
    the loop's clock (as ``can.player`` would); ``after``: a peer that runs first until
    it stops sending."""

    def __init__(self, channel: str, clock: VirtualClock, frames: list[can.Message],
                 after: Sensors | None = None) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel, ignore_config=True)
        self.clock, self.frames, self.after = clock, list(frames), after
        self.last = -math.inf
        self.replayed = 0

    def __call__(self, now: float) -> None:
        if self.after is not None and self.after.sent < (self.after.stop_after or 0):
            self.after(now)
            self.last = self.clock()
            return
        if now <= self.last:
            self.clock.advance(1e-3)
        self.last = self.clock()
        while self.frames:
            msg = self.frames.pop(0)
            self.bus.send(can.Message(arbitration_id=msg.arbitration_id, data=msg.data,
                                      is_extended_id=False))
            self.replayed += 1
            if msg.arbitration_id == 0x020:
                break


def _node(channel: str, clock: VirtualClock, tmp_path, peer, duration: float = 0.3,
          start_timeout_s: float = 5.0, fv: int | None = None
          ) -> tuple[ControllerNode, can.BusABC]:
    """The controller; ``fv``: its session's first freshness value (default: the clock)."""
    cfg = load_config()
    opts = LoopOptions(duration_s=duration, controller="pid", gain_set="control",
                       sync_to_feedback=False, spin_s=0.0, start_timeout_s=start_timeout_s)
    node = ControllerNode(can.Bus(interface="virtual", channel=channel, ignore_config=True),
                          cfg, opts, tmp_path, clock=clock, sleep=clock.sleep, wall=clock,
                          peer=peer, event=lambda line: None,
                          codec=Codec.load(secoc_key=KEY, fv=fv))
    monitor = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    return node, monitor


def _um(ys) -> set[int]:
    """Positions in whole um (the sensors send whole um; the log holds the decoded value)."""
    return {round(float(y) * 1e6) for y in ys}


def _commands(monitor: can.BusABC) -> list:
    rx = Codec.load(secoc_key=KEY).receiver()
    out = []
    while (msg := monitor.recv(0.0)) is not None:
        r = rx.decode(msg)
        if r.name == "VALVE_CMD":
            out.append(r)
    return out


def _recording(tmp_path, offset: float = 5e-3) -> tuple[list[can.Message], int]:
    """The sensors' frames of a 0.3 s run under its own controller session, and the first
    freshness value above that session (where a valve that took its commands makes the next
    session start: VALVE_FV; a virtual-time run's session runs ahead of the wall clock that
    would seed it otherwise, docs/safety.md)."""
    channel = f"test-fbauth-{uuid.uuid4().hex[:8]}"
    clock = VirtualClock()
    sensors = Sensors(channel, clock, offset=offset)
    node, monitor = _node(channel, clock, tmp_path / "recorded", sensors)
    sensors.node = node
    recorder = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    try:
        node.run()
        assert node.sup.fault is F.NONE and node.intake.auth_errors == 0, node.sup.message
        frames = []
        while (msg := recorder.recv(0.0)) is not None:
            if msg.arbitration_id in RECORDED_IDS:
                frames.append(msg)
    finally:
        for b in (node.bus, monitor, recorder, sensors.bus):
            b.shutdown()
    assert len(frames) > 300
    return frames, node.codec.freshness + 16


def test_signed_feedback_runs_as_before(tmp_path) -> None:
    channel = f"test-fbauth-{uuid.uuid4().hex[:8]}"
    clock = VirtualClock()
    sensors = Sensors(channel, clock)
    node, monitor = _node(channel, clock, tmp_path / "run", sensors)
    sensors.node = node
    try:
        result = node.run()
        cmds = _commands(monitor)
    finally:
        for b in (node.bus, monitor, sensors.bus):
            b.shutdown()
    assert node.sup.state is S.SAFE and node.sup.fault is F.NONE, node.sup.message
    assert result.ticks == 300 and node.intake.auth_errors == 0
    assert sum(c.signals["enable"] for c in cmds) == 300
    log = read_csv(tmp_path / "run" / "log.csv")
    assert _um(log["y"]) <= _um(sensors.positions)


def test_a_replay_of_recorded_feedback_into_a_listening_controller_drives_nothing(
        tmp_path) -> None:
    frames, fv = _recording(tmp_path)
    channel = f"test-fbauth-{uuid.uuid4().hex[:8]}"
    clock = VirtualClock()
    replay = Replay(channel, clock, frames)
    node, monitor = _node(channel, clock, tmp_path / "listening", replay, start_timeout_s=0.5,
                          fv=fv)
    try:
        with pytest.raises(BenchError, match="did not verify with this controller's SecOC"):
            node.run()
        cmds = _commands(monitor)
    finally:
        for b in (node.bus, monitor, replay.bus):
            b.shutdown()
    assert replay.replayed > 300  # the recording went out, sample by sample
    assert node.result.ticks == 0 and node.step is None  # no command computed from it
    assert S.RUNNING not in {tr.to for tr in node.sup.transitions}
    assert not any(c.signals["enable"] for c in cmds)
    assert node.intake.auth_errors > 0 and node.intake.auth_startup  # counted, named
    assert node.intake.rx_ok < len(frames)
    assert clock() <= 0.5 + 1e-3  # refused within start_timeout_s (rac run: exit 2)


def test_a_replay_after_the_sensors_stop_is_lost_feedback_within_the_bound(tmp_path) -> None:
    frames, fv = _recording(tmp_path)  # positions 5 mm off: what the replay would bring in
    channel = f"test-fbauth-{uuid.uuid4().hex[:8]}"
    clock = VirtualClock()
    sensors = Sensors(channel, clock, stop_after=100)
    replay = Replay(channel, clock, frames, after=sensors)
    node, monitor = _node(channel, clock, tmp_path / "run", replay, fv=fv)
    sensors.node = node
    try:
        node.run()
        cmds = _commands(monitor)
    finally:
        for b in (node.bus, monitor, replay.bus, sensors.bus):
            b.shutdown()
    sup = node.sup
    assert sup.state is S.SAFE and sup.fault is F.RX_TIMEOUT, sup.message
    safe = next(tr for tr in sup.transitions if tr.to is S.SAFE)
    last = sensors.last_tick
    assert 0 < safe.tick - last <= sup.cfg.stale_ticks
    log = read_csv(tmp_path / "run" / "log.csv")
    # never a replayed position (5 mm off); y is the estimator's after the last sample
    assert max(_um(log["y"])) < max(_um(sensors.positions)) + 100 < 5000
    assert set(log["u"][safe.tick:]) == {0.0}
    assert not any(c.signals["enable"] for c in cmds[safe.tick + 1:])
    assert node.intake.auth_errors > 100
    assert sup.e2e_errors <= 1  # the first replayed PRES_FB's counter jumps; then none


def test_a_forged_pos_fb_is_rejected_and_the_run_goes_on(tmp_path) -> None:
    channel = f"test-fbauth-{uuid.uuid4().hex[:8]}"
    clock = VirtualClock()
    sensors = Sensors(channel, clock, forge=lambda i: 0.1 if 50 <= i < 60 else None)
    node, monitor = _node(channel, clock, tmp_path / "run", sensors)
    sensors.node = node
    try:
        result = node.run()
    finally:
        for b in (node.bus, monitor, sensors.bus):
            b.shutdown()
    assert node.sup.fault is F.NONE and result.ticks == 300, node.sup.message
    log = read_csv(tmp_path / "run" / "log.csv")
    assert 100_000 not in _um(log["y"]) and _um(log["y"]) <= _um(sensors.positions)  # 1 a tick
    assert node.intake.auth_errors == 10 and result.rx_bad["POS_FB_AUTH_ERROR"] == 10
    assert node.sup.e2e_errors == 0  # the forged frames did not disturb the genuine stream
