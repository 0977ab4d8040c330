"""A second controller session against a simulator that stayed up (issue 12, item 8): adopted
at once, or refused with a message, within a bounded time, in lockstep and in real time.

A lockstep session sends a command per simulated tick, faster than the wall clock that seeds a
new session's freshness, so the next session starts below what the valve accepted last. Here
that start is set explicitly (``Codec.load(fv=...)``: the first session's own start), so the
test does not depend on how fast the machine is. Before, the valve refused the new session's
syncs and the session climbed one freshness value per re-send (52 s for a 3 s run, seen),
RUNNING with every command rejected; with a key that differs it waited for ever.
"""

from __future__ import annotations

import threading
import time
import uuid

import pytest

from bench.config import load_config
from bench.loop import ControllerNode, LoopOptions
from dbc import secoc
from dbc.codec import Codec
from dbc.enums import ControllerState, FaultCode
from sim_bus.node import SimNode
from sim_bus.plant import make_plant
from tests.support.vbus import open_virtual
from tests.support.virtual_bench import virtual_bench

DURATION = 0.3
OTHER_KEY = bytes(range(16))


def _lockstep_session(channel, cfg, tmp_path, fv, key=None, timeout_s=2.0):
    opts = LoopOptions(mode="lockstep", duration_s=DURATION, gain_set="control",
                       lockstep_timeout_s=timeout_s)
    codec = Codec.load(secoc_key=key or cfg.secoc.key_bytes, fv=fv)
    node = ControllerNode(open_virtual(channel), cfg, opts, tmp_path, codec=codec,
                          event=lambda line: None)
    t0 = time.monotonic()
    try:
        node.run()
    finally:
        node.bus.shutdown()
    return node, time.monotonic() - t0


@pytest.fixture
def lockstep_sim():
    cfg = load_config()
    channel = f"test-second-{uuid.uuid4().hex[:8]}"
    sim = SimNode(open_virtual(channel), make_plant("control", cfg.plant, seed=0),
                  Codec.load(secoc_key=cfg.secoc.key_bytes), mode="lockstep", dt=cfg.loop.dt,
                  resend_s=0.1)
    thread = threading.Thread(target=sim.run, daemon=True)
    thread.start()
    yield cfg, channel, sim
    sim.stop()
    thread.join(10.0)


def test_lockstep_a_second_session_below_the_valve_is_adopted_at_once(lockstep_sim,
                                                                      tmp_path) -> None:
    cfg, channel, sim = lockstep_sim
    fv0 = secoc.initial_fv()
    first, _ = _lockstep_session(channel, cfg, tmp_path / "1", fv0)
    assert first.sup.fault is FaultCode.NONE, first.sup.message
    assert sim.gate.last_fv >= fv0 + first.result.ticks - 1  # the valve took them all
    second, wall = _lockstep_session(channel, cfg, tmp_path / "2", fv0)  # the same start
    assert second.sup.fault is FaultCode.NONE, second.sup.message
    assert second.result.ticks == round(DURATION / cfg.loop.dt)
    assert sim.syncs_adopted == 2
    assert sim.syncs_refused == 0  # its first sync was above the valve's freshness already
    assert wall < 20.0  # a hang guard, not a timing goal: it was 20-40x the run's length


def test_lockstep_a_session_with_another_key_is_refused_with_a_message(lockstep_sim,
                                                                       tmp_path) -> None:
    cfg, channel, sim = lockstep_sim
    node, wall = _lockstep_session(channel, cfg, tmp_path / "1", None, key=OTHER_KEY,
                                   timeout_s=1.0)
    sup = node.sup
    assert sup.state is ControllerState.FAULT and sup.fault is FaultCode.SESSION_REFUSED
    assert "key" in sup.message, sup.message
    assert sim.k == 0 and sim.syncs_adopted == 0
    assert wall < 20.0  # ended by itself: 3 VALVE_FV (re-sends), then the 1 s re-send limit
    assert node.result.ticks <= 1 and "key" in node.result.reason  # the run ended there


def _realtime(tmp_path, monkeypatch, second_key=None):
    cfg = load_config()
    with virtual_bench(monkeypatch, cfg, tag="test-second-rt") as vb:
        sim, vc = vb.sim, vb.clock
        # the lock-in (valve disabled, 0.3 s) is when the session meets the valve's VALVE_FV
        opts = LoopOptions(duration_s=DURATION, gain_set="control", spin_s=0.0)
        # the first session far ahead of the clock (as after a lockstep run), the second at it
        fv0 = secoc.initial_fv(vc())
        nodes = []
        for i, (fv, key) in enumerate(((fv0 + 10**6, None), (fv0, second_key))):
            codec = Codec.load(secoc_key=key or cfg.secoc.key_bytes, fv=fv)
            node = vb.controller(cfg, opts, tmp_path / str(i), codec=codec)
            node.run()
            nodes.append((node, sim.commands_ok))
            for _ in range(200):  # the next session starts a moment later: the valve ticks on,
                vc.sleep(1e-3)  # its watchdog runs out
                sim.realtime_tick(vc())
    return sim, nodes


def test_realtime_a_second_session_below_the_valve_is_adopted_within_a_status_cycle(
        tmp_path, monkeypatch) -> None:
    sim, ((first, ok1), (second, ok2)) = _realtime(tmp_path, monkeypatch)
    assert first.sup.fault is FaultCode.NONE, first.sup.message
    assert sim.syncs_adopted == 2
    # its first sync was above the valve's VALVE_FV: adopted at once, every command taken
    assert ok2 - ok1 >= second.result.ticks, (ok1, ok2, second.result.ticks)
    assert second.sup.fault is FaultCode.NONE, second.sup.message


def test_realtime_a_session_with_another_key_is_refused_with_a_message(tmp_path,
                                                                       monkeypatch) -> None:
    sim, (_, (second, _)) = _realtime(tmp_path, monkeypatch, second_key=OTHER_KEY)
    sup = second.sup
    assert sup.state is ControllerState.FAULT and sup.fault is FaultCode.SESSION_REFUSED
    trip = next(tr for tr in sup.transitions if tr.to is ControllerState.FAULT)
    assert trip.tick == 0  # seen in the lock-in, before the first control tick: nothing moved
    assert not any(tr.to is ControllerState.RUNNING for tr in sup.transitions)
    assert "key" in sup.message
    assert sim.syncs_adopted == 1
