"""SecOC on the simulator node: forged, replayed, rogue-ahead and wrong-key VALVE_CMDs are
rejected and counted; a restarted controller is adopted once the valve has gone to 0 V.

The node's realtime tick is driven directly in virtual time on python-can's ``virtual`` bus,
as in ``test_faults.py``; the controller's side is a keyed codec sending SECOC_SYNC first.
"""

from __future__ import annotations

import uuid

import pytest

from dbc.codec import Codec
from dbc.enums import Status
from sim_bus.faults import FaultInjector
from sim_bus.node import SimNode
from sim_bus.plant import make_plant
from tests.support.vbus import open_virtual

DT = 1e-3
KEY = bytes(range(16))
FV0 = 5_000_000


class Controller:
    """The controller's side: a keyed codec, a sync before the first command, every 100."""

    def __init__(self, channel: str, fv: int = FV0, key: bytes = KEY) -> None:
        self.codec = Codec.load(secoc_key=key, fv=fv)
        self.bus = open_virtual(channel)
        self.sent = 0

    def send(self, u: float) -> None:
        if self.sent % 100 == 0:
            self.bus.send(self.codec.encode_secoc_sync())
        self.bus.send(self.codec.encode_valve_command(u))
        self.sent += 1


def setup(faults: list[str] | None = None, node_key: bytes | None = KEY
          ) -> tuple[SimNode, Controller, str, FaultInjector | None]:
    channel = f"test-secoc-{uuid.uuid4().hex[:8]}"
    node_bus = open_virtual(channel)
    ctl = Controller(channel)
    inj = None if faults is None else FaultInjector(faults, seed=0,
                                                    rogue_bus=open_virtual(channel))
    node = SimNode(node_bus, make_plant("control", seed=0), Codec.load(secoc_key=node_key),
                   dt=DT, faults=inj)
    return node, ctl, channel, inj


def drive(node: SimNode, ctl: Controller | None, ticks: range, u=lambda k: 1.0 + 1e-3 * k
          ) -> list[float]:
    applied = []
    for k in ticks:
        if ctl is not None:
            ctl.send(u(k))
        node.realtime_tick(k * DT)
        applied.append(node.command)
    return applied


def test_the_controller_drives_the_valve_from_its_first_command() -> None:
    node, ctl, _, _ = setup()
    applied = drive(node, ctl, range(250))
    assert applied == [pytest.approx(1.0 + 1e-3 * k) for k in range(250)]
    assert node.commands_ok == 250 and node.commands_rejected_total == 0
    assert node.syncs_adopted == 1 and node.syncs_rejected == 0
    assert "auth 0/0" in node.status_line()


@pytest.mark.parametrize("ahead", [1, 2])
def test_a_rogue_aligned_just_ahead_is_rejected_as_auth_error(ahead: int) -> None:
    """The gap of the counter-only source rule: now the MAC decides."""
    node, ctl, _, inj = setup([f"rogue:u=-9.5,ahead={ahead},at=0.005"])
    applied = drive(node, ctl, range(200))
    assert applied == [pytest.approx(1.0 + 1e-3 * k) for k in range(200)]
    assert node.commands_ok == 200
    assert inj is not None and inj.rogue_sent == 195
    assert node.commands_rejected == {Status.AUTH_ERROR: 194}  # the last one is still queued
    assert node.stats()["rejected_AUTH_ERROR"] == 194
    assert "auth 194/0" in node.status_line()


@pytest.mark.parametrize("lag", [14, 15])
def test_replayed_commands_one_or_two_counts_ahead_are_rejected(lag: int) -> None:
    node, ctl, _, inj = setup([f"replay:lag={lag}"])
    applied = drive(node, ctl, range(200))
    assert applied == [pytest.approx(1.0 + 1e-3 * k) for k in range(200)]
    assert inj is not None and inj.rogue_sent > 150
    assert set(node.commands_rejected) == {Status.AUTH_ERROR}
    assert node.commands_rejected_total == inj.rogue_sent - 1


def test_without_secoc_the_same_replay_takes_the_valve_over() -> None:
    """The reference case: counters alone accept a recorded frame one count ahead."""
    channel = f"test-secoc-{uuid.uuid4().hex[:8]}"
    node_bus = open_virtual(channel)
    ctl = Codec.load()
    ctl_bus = open_virtual(channel)
    inj = FaultInjector(["replay:lag=15,at=0.05"], seed=0, rogue_bus=open_virtual(channel))
    node = SimNode(node_bus, make_plant("control", seed=0), Codec.load(), dt=DT, faults=inj)
    applied = []
    for k in range(100):
        ctl_bus.send(ctl.encode_valve_command(1.0 + 1e-3 * k))
        node.realtime_tick(k * DT)
        applied.append(node.command)
    assert applied[-1] != pytest.approx(1.0 + 1e-3 * 99)  # an old command is applied


def test_forged_and_wrong_key_commands_and_syncs_are_rejected() -> None:
    node, ctl, channel, _ = setup()
    drive(node, ctl, range(10))
    forger = Controller(channel, fv=ctl.codec.freshness, key=bytes(range(1, 17)))
    forger.bus.send(forger.codec.encode_secoc_sync())  # MAC with the wrong key
    forger.bus.send(forger.codec.encode_valve_command(-9.5))  # the right FV, the wrong key
    applied = drive(node, ctl, range(10, 20))
    assert applied == [pytest.approx(1.0 + 1e-3 * k) for k in range(10, 20)]
    assert node.commands_rejected == {Status.AUTH_ERROR: 1}
    assert node.syncs_rejected == 1


def test_a_node_with_another_key_accepts_nothing() -> None:
    node, ctl, _, _ = setup(node_key=bytes(range(1, 17)))
    applied = drive(node, ctl, range(100))
    assert set(applied) == {0.0} and node.commands_ok == 0
    assert node.syncs_rejected == 1 and node.commands_rejected == {Status.NO_FRESHNESS: 100}


def test_a_restarted_controller_is_adopted_after_the_watchdog_and_an_old_one_is_not() -> None:
    node, ctl, channel, _ = setup()
    drive(node, ctl, range(300))
    first_fv = ctl.codec.freshness
    # an immediate restart: its sync is ignored while the old session still holds the valve
    ctl2 = Controller(channel, fv=first_fv + 10_000)
    applied = drive(node, ctl2, range(300, 500))
    held_until = next(i for i, u in enumerate(applied) if u == 0.0)  # the watchdog: 50 ms
    assert 45 <= held_until <= 55
    back = next(i for i, u in enumerate(applied) if u != 0.0 and i > held_until)
    assert back <= 101  # the next sync after the watchdog, 100 commands after the first
    assert applied[back:] == [pytest.approx(1.0 + 1e-3 * k) for k in range(300 + back, 500)]
    assert node.syncs_adopted == 2
    # a replayed earlier session (lower FV) is refused even while the valve is idle
    drive(node, None, range(500, 600))
    old = Controller(channel, fv=FV0 + 50)
    applied = drive(node, old, range(600, 800))
    assert set(applied) == {0.0} and node.syncs_refused == 2
