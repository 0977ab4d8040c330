"""The simulator node's command latency: lockstep at the configured latency (as offline),
real time on arrival or at the next cycle. Virtual bus, virtual time; no test asserts timing."""

from __future__ import annotations

import dataclasses
import threading
import time
import uuid

import pytest

from bench.config import load_config
from bench.timing import acting_latency, run_latency
from dbc.codec import Codec
from sim_bus.latency import DelayedCommand
from sim_bus.node import SimNode
from sim_bus.plant import make_plant
from tests.support.vbus import open_virtual

DT = 1e-3
POS_TOL = 0.5e-7 + 1e-12  # half the POS_FB step
COMMANDS = [0.0] * 5 + [4.0] * 20 + [-2.5] * 25  # exact in VALVE_CMD's 0.5 mV steps


@pytest.fixture
def channel() -> str:
    return f"test-latency-{uuid.uuid4().hex[:8]}"


def offline(commands: list[float], latency: float, kind: str = "full"):
    """(measured feedback per tick, final truth) of a plant stepped as bench/offline.py does."""
    plant = make_plant(kind)
    delay = DelayedCommand(latency, DT)
    out = []
    for u in commands:
        out.append(plant.measure())
        delay.step(plant, u)
    return out, plant.truth()


def lockstep_run(channel: str, latency: float, commands: list[float]):
    """A lockstep node answered with ``commands`` in turn; the positions it sent, its plant."""
    codec = Codec.load()
    node = SimNode(open_virtual(channel), make_plant("full"), Codec.load(), mode="lockstep",
                   dt=DT, resend_s=5.0, latency_s=latency)
    bus = open_virtual(channel)
    rx = codec.receiver()
    runner = threading.Thread(target=node.run, kwargs={"max_ticks": len(commands)},
                              daemon=True)
    runner.start()
    positions, answered = [], 0
    give_up = time.monotonic() + 60.0  # a hang guard, not a timing assertion
    while answered < len(commands):
        assert time.monotonic() < give_up
        msg = bus.recv(5.0)
        assert msg is not None, "the simulator went silent"
        r = rx.decode(msg)
        if r.name == "POS_FB":  # after its PRES_FB: the sample is complete
            positions.append(r.signals["position"])
            bus.send(codec.encode_valve_command(commands[answered], fb_counter=r.counter))
            answered += 1
    runner.join(5.0)
    assert not runner.is_alive() and node.ticks == len(commands)
    return positions, node


@pytest.mark.parametrize(("policy", "expected"), [("on-arrival", 505e-6),
                                                  ("next-cycle", 1e-3)])
def test_lockstep_applies_the_configured_latency_as_offline(channel, policy, expected) -> None:
    cfg = load_config()
    cfg = dataclasses.replace(cfg, timing=dataclasses.replace(
        cfg.timing, latency="model", valve_policy=policy))
    assert run_latency(cfg) == pytest.approx(505e-6)  # at the valve (POS_FB 8 bytes, tagged)
    latency = acting_latency(cfg, run_latency(cfg))
    assert latency == pytest.approx(expected)
    positions, node = lockstep_run(channel, latency, COMMANDS)
    want, truth = offline(COMMANDS, latency)
    assert node.plant.truth() == truth  # bit for bit: the same split steps
    for got, w in zip(positions, want, strict=True):
        assert abs(got - w[0]) <= POS_TOL
    assert node.stats()["latency_applied_s"] == latency


def test_lockstep_latency_is_the_expected_delay(channel) -> None:
    # the 4 V step computed at tick 5 acts from 5 ms + L: on-arrival 475 us in, next-cycle
    # at tick 6, and nothing has moved before
    _, arrival = lockstep_run(channel, 475e-6, COMMANDS[:7])
    _, cycle = lockstep_run(channel + "b", 1e-3, COMMANDS[:7])
    rest = make_plant("full").truth()
    switched = make_plant("full")
    split = ((475e-6, DT - 475e-6))
    for u, dt in ((0.0, DT),) * 5 + ((0.0, split[0]), (4.0, split[1])) + ((4.0, split[0]),
                                                                           (4.0, split[1])):
        switched.step(u, dt)  # the node's split ticks, by hand
    got = arrival.plant.truth()
    assert (got.y, got.v, got.p1, got.spool) == (switched.truth().y, switched.truth().v,
                                                 switched.truth().p1, switched.truth().spool)
    assert got.spool > 0.5
    moved = make_plant("full")
    for u in (0.0,) * 6 + (4.0,):
        moved.step(u, DT)
    assert cycle.plant.truth() == moved.truth()  # the step acts over tick 6 only
    _, zero = lockstep_run(channel + "c", 0.0, COMMANDS[:7])
    assert zero.plant.truth().spool > arrival.plant.truth().spool > cycle.plant.truth().spool
    assert rest.spool == 0.0


def realtime_run(channel: str, policy: str, arrive_after: float, commands: list[float],
                 stalled: range = range(0)):
    """Real time in virtual time: after each tick's sample the controller answers with its
    command, stamped ``arrive_after`` the sample (the bus keeps the stamp). In the ticks
    ``stalled`` the node does not run (its process stalled); the commands still come."""
    codec = Codec.load()
    node = SimNode(open_virtual(channel), make_plant("full"), Codec.load(), mode="realtime",
                   dt=DT, valve_policy=policy, frame_clock_offset=0.0)
    bus = open_virtual(channel, preserve_timestamps=True)
    positions = []
    counter = None
    for k, u in enumerate(commands):
        if k in stalled:
            msg = codec.encode_valve_command(u, fb_counter=counter)
            msg.timestamp = k * DT + arrive_after
            bus.send(msg)
            continue
        node.realtime_tick(k * DT)
        counter = None
        while (msg := bus.recv(0.0)) is not None:
            r = codec.receiver().decode(msg)
            if r.name == "POS_FB":
                positions.append(r.signals["position"])
                counter = r.counter
        msg = codec.encode_valve_command(u, fb_counter=counter)
        msg.timestamp = k * DT + arrive_after
        bus.send(msg)
    return positions, node


@pytest.mark.parametrize(("policy", "acts_after"), [("on-arrival", 0.3e-3),
                                                    ("next-cycle", 1e-3)])
def test_realtime_valve_policy_gives_the_expected_delay(channel, policy, acts_after) -> None:
    positions, node = realtime_run(channel, policy, 0.3e-3, COMMANDS)
    want, _ = offline(COMMANDS, acts_after)
    assert len(positions) == len(COMMANDS)
    for got, w in zip(positions, want, strict=True):
        assert abs(got - w[0]) <= POS_TOL
    stats = node.latency_stats()
    assert stats["latency_arrival_s"] == pytest.approx(0.3e-3, abs=1e-9)
    assert stats["latency_applied_s"] == pytest.approx(acts_after, abs=1e-9)
    # the 4 V step moved the piston: the comparison above is not of a plant at rest
    assert max(positions) - min(positions) > 1e-5


@pytest.mark.parametrize("policy", ["on-arrival", "next-cycle"])
def test_after_a_stall_the_commands_act_from_their_arrival(channel, policy) -> None:
    """The node stalls over ticks 24-27 while the -2.5 V step arrives (tick 25): the plant
    it catches up is the one that took each command on time, as the valve would have."""
    stall = range(24, 28)
    _, on_time = realtime_run(channel, policy, 0.3e-3, COMMANDS)
    _, stalled = realtime_run(channel + "s", policy, 0.3e-3, COMMANDS, stall)
    assert stalled.ticks_caught_up == len(stall) and stalled.k == on_time.k
    got, want = stalled.plant.truth(), on_time.plant.truth()
    for name in ("y", "v", "p1", "p2", "spool"):
        assert getattr(got, name) == pytest.approx(getattr(want, name), rel=1e-9, abs=1e-12)
    # the step the stall swallowed, had it acted only after the stall (the newest command
    # applied from the tick after it): far from the plant the valve gave
    late = make_plant("full")
    shift = 1 if policy == "next-cycle" else 0  # next cycle: each acts a tick after its sample
    acting = [0.0] * shift + COMMANDS[:len(COMMANDS) - shift]
    for k, u in enumerate(acting):
        if k in range(25, 28 + shift):
            u = 4.0
        late.step(u, DT)
    assert abs(late.truth().y - want.y) > 1e3 * max(abs(got.y - want.y), 1e-12)


def test_realtime_on_arrival_differs_from_the_next_cycle(channel) -> None:
    arrival, _ = realtime_run(channel, "on-arrival", 0.3e-3, COMMANDS)
    cycle, _ = realtime_run(channel + "b", "next-cycle", 0.3e-3, COMMANDS)
    assert arrival[:7] == cycle[:7]  # nothing acts before tick 5 + 0.3 ms
    assert max(abs(a - c) for a, c in zip(arrival, cycle, strict=True)) > 1e-6


def test_valve_policy_is_checked(channel) -> None:
    with pytest.raises(ValueError, match="valve_policy"):
        SimNode(open_virtual(channel), make_plant("full"), Codec.load(), valve_policy="soon")
