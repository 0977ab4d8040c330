"""The valve's SecOC freshness across a restart (issue 12, item 10): a replayed recording of an
earlier session (its SECOC_SYNC and VALVE_CMDs) moved a freshly started valve; with the store
it is refused, and a genuine new session, started above the valve's VALVE_FV, is adopted."""

from __future__ import annotations

import uuid

import can
import pytest

from bench.config import load_config
from dbc import secoc
from dbc.codec import Codec
from sim_bus.freshness_store import RESERVE, FreshnessStore, FreshnessStoreError
from sim_bus.node import SimNode
from sim_bus.plant import make_plant
from tests.support.vbus import open_virtual

KEY = load_config().secoc.key_bytes


def test_the_store_reserves_ahead_and_restores_no_less_than_was_accepted(tmp_path) -> None:
    path = tmp_path / "valve_fv"
    store = FreshnessStore(path)
    assert store.restored == 0
    for fv in range(1000, 1000 + 3 * RESERVE):
        store.accepted(fv)
    assert store.writes == 4  # at the start (the place is writable), then once per reservation
    again = FreshnessStore(path)
    assert again.restored >= 1000 + 3 * RESERVE - 1


def test_a_place_it_cannot_write_is_refused_at_the_start(tmp_path) -> None:
    """A read-only home (CI's VM) stopped the simulator at its first sync: now at its start."""
    (tmp_path / "valve_fv.tmp").mkdir()  # where it writes first: no file can go there
    with pytest.raises(FreshnessStoreError, match="cannot keep the valve's freshness"):
        FreshnessStore(tmp_path / "valve_fv")


def test_a_write_that_fails_later_is_counted_and_the_valve_goes_on(tmp_path) -> None:
    store = FreshnessStore(tmp_path / "valve_fv")
    (tmp_path / "valve_fv.tmp").mkdir()  # from here on no write can succeed
    for fv in range(0, 2 * RESERVE + 1):
        store.accepted(fv)
    assert store.write_errors == 3 and store.reserved == 3 * RESERVE  # one try per reservation


@pytest.mark.parametrize("text", ["", "nan", "-1", "x" * 100, str(1 << 64)])
def test_an_unreadable_store_is_refused(tmp_path, text) -> None:
    path = tmp_path / "valve_fv"
    path.write_text(text)
    with pytest.raises(FreshnessStoreError, match="valve_fv"):
        FreshnessStore(path)


def _valve(store: FreshnessStore | None) -> SimNode:
    bus = open_virtual(f"test-fv-{uuid.uuid4().hex[:8]}")
    return SimNode(bus, make_plant("control"), Codec.load(secoc_key=KEY), mode="realtime",
                   spin_s=0.0, fv_store=store)


def _session(n: int, fv: int) -> list[can.Message]:
    """A controller session as recorded on the bus: its sync, then n commands."""
    codec = Codec.load(secoc_key=KEY, fv=fv)
    return [codec.encode_secoc_sync(), *(codec.encode_valve_command(5.0) for _ in range(n))]


def _feed(valve: SimNode, frames: list[can.Message]) -> int:
    taken = 0
    for msg in frames:
        taken += valve.handle_frame(msg)
        valve._last_command_at = None  # each frame as if the valve were idle (worst case)
    return taken


@pytest.mark.parametrize("stored", [True, False], ids=["store", "memory-only"])
def test_a_replayed_session_after_a_restart(tmp_path, stored) -> None:
    path = tmp_path / "valve_fv"
    fv0 = secoc.initial_fv()
    recorded = _session(50, fv0)
    first = _valve(FreshnessStore(path) if stored else None)
    assert _feed(first, recorded) == 50  # the genuine session
    later = _session(50, fv0 + 1000)  # a later genuine session: the valve's last FV above
    assert _feed(first, later) == 50
    first.bus.shutdown()
    restarted = _valve(FreshnessStore(path) if stored else None)  # power cycle
    try:
        taken = _feed(restarted, recorded)  # the attacker replays the old recording
        if not stored:
            assert taken == 50  # the hazard: the old session moves the valve again
            return
        assert taken == 0 and restarted.syncs_refused >= 1
        assert restarted.gate.last_fv >= fv0 + 1000 + 49  # announced in VALVE_FV
        # a genuine new controller reads VALVE_FV and starts above it: adopted
        valve_fv = Codec.load(secoc_key=KEY).receiver().decode(
            restarted.codec.encode_valve_fv(restarted.gate.last_fv))
        ctrl = Codec.load(secoc_key=KEY, fv=fv0 + 2000)
        assert ctrl.start_above(int(valve_fv.signals["valve_fv_high"]))
        fresh = [ctrl.encode_secoc_sync(), *(ctrl.encode_valve_command(1.0) for _ in range(5))]
        assert _feed(restarted, fresh) == 5
    finally:
        restarted.bus.shutdown()
