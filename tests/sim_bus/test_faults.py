"""Fault injection (``sim_bus/faults.py``): what a receiver on the other side of the bus sees.

The node's tick core is driven directly in one thread on python-can's ``virtual`` bus (it
delivers on ``send``), realtime in virtual time, as ``test_node.py`` does. A codec Receiver on
the controller's side decodes every frame; nothing asserts wall-clock timing.
"""

from __future__ import annotations

import math
import uuid
from typing import Any

import pytest

from bench.cli.main import main
from canbus.clock import VirtualClock
from canbus.receive import drain
from dbc.codec import Codec
from dbc.enums import Status
from dbc.receiver import Decoded
from sim_bus.faults import (
    FLOOD_MAX_PER_TICK,
    FaultInjector,
    FaultSpec,
    FaultSpecError,
    from_config,
    parse_fault,
)
from sim_bus.node import SimNode
from sim_bus.plant import make_plant
from tests.support.vbus import open_virtual

DT = 1e-3



class Side:
    """The controller's side of one bus: its codec, a Receiver, every frame per tick."""

    def __init__(self, channel: str) -> None:
        self.codec = Codec.load()
        self.rx = self.codec.receiver()
        self.bus = open_virtual(channel)
        self.ticks: list[list[Decoded]] = []

    def collect(self) -> list[Decoded]:
        out = [self.rx.decode(m) for m in drain(self.bus, frozenset(), limit=100_000)]
        self.ticks.append(out)
        return out

    def all(self, name: str | None = None) -> list[Decoded]:
        return [r for t in self.ticks for r in t if name is None or r.name == name]


def setup(faults: list[str] | None, kind: str = "control", seed: int = 0,
          rogue: bool = False, **kw: Any) -> tuple[SimNode, Side, FaultInjector | None]:
    channel = f"test-faults-{uuid.uuid4().hex[:8]}"
    node_bus = open_virtual(channel)
    side = Side(channel)
    inj = None
    if faults is not None:
        inj = FaultInjector(faults, seed=seed, rogue_bus=open_virtual(channel) if rogue else None)
    node = SimNode(node_bus, make_plant(kind, seed=seed), Codec.load(), dt=DT, faults=inj, **kw)
    return node, side, inj


def run(node: SimNode, side: Side, n: int, u: float | None = 2.0) -> None:
    """n realtime ticks in virtual time; the controller sends ``u`` before each (None: not)."""
    for k in range(n):
        if u is not None:
            side.bus.send(side.codec.encode_valve_command(u))
        node.realtime_tick(k * DT)
        side.collect()


def per_tick(side: Side, name: str) -> list[list[Decoded]]:
    return [[r for r in t if r.name == name] for t in side.ticks]


# -- parsing ------------------------------------------------------------------------------


def test_parse_fault_specs() -> None:
    f = parse_fault("drop:p=0.05")
    assert (f.name, f.params["p"], f.params["frame"], f.at, f.duration) == (
        "drop", 0.05, "feedback", 0.0, math.inf)
    f = parse_fault("freeze:sensor=position,at=2.0")
    assert (f.params["sensor"], f.at) == ("position", 2.0)
    f = parse_fault(" delay : ticks=3, jitter=2, at=1, duration=0.5 ")
    assert (f.params["ticks"], f.params["jitter"], f.at, f.duration) == (3, 2, 1.0, 0.5)
    assert parse_fault("unknown:id=0x7F1").params["id"] == 0x7F1
    assert parse_fault("stop:at=3") == FaultSpec("stop", {}, 3.0)


@pytest.mark.parametrize(
    ("text", "words"),
    [("boom", ["unknown fault 'boom'", "drop"]), ("drop:q=1", ["drop", "'q'"]),
     ("drop:p=2", ["drop", "p=2"]), ("drop:p=x", ["drop", "p=x", "number"]),
     ("drop:p", ["drop", "KEY=VALUE"]), ("delay:ticks=1.5", ["delay", "ticks", "integer"]),
     ("spike:sensor=p1", ["spike", "'offset'", "required"]),
     ("freeze:sensor=speed", ["freeze", "sensor=speed"]),
     (f"flood:n={FLOOD_MAX_PER_TICK + 1}", ["flood", "n="]), ("stop:at=-1", ["stop", "at="]),
     ("beta:fraction=0", ["beta", "fraction"]), ("drop:duration=0", ["drop", "duration"]),
     ("drop:p=0.1,p=0.2", ["drop", "twice"])],
)
def test_bad_specs_name_the_fault_and_parameter(text: str, words: list[str]) -> None:
    with pytest.raises(FaultSpecError) as err:
        parse_fault(text)
    for w in words:
        assert w in str(err.value)


def test_bind_checks_frames_ids_and_the_rogue_bus() -> None:
    for spec, words in (("drop:frame=VALVE_CMD", "frame=VALVE_CMD"),
                        ("unknown:id=0x20", "POS_FB"), ("rogue", "rogue_bus")):
        with pytest.raises(FaultSpecError, match=words):
            setup([spec])


def test_cli_parses_faults_and_names_a_bad_one(capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit):
        main(["sim", "--fault", "drop:p=0.05", "--fault", "freeze:sensor=height"])
    err = capsys.readouterr().err
    assert "--fault" in err and "freeze" in err and "sensor=height" in err


@pytest.mark.realtime
def test_rac_sim_with_a_stop_fault_exits_crashed(capsys: pytest.CaptureFixture) -> None:
    channel = f"test-faults-{uuid.uuid4().hex[:8]}"
    argv = ["sim", "--interface", "virtual", "--channel", channel, "--plant", "control",
            "--duration", "1.0", "--fault", "drop:p=0.5", "--fault", "stop:at=0.02"]
    assert main(argv) == 3
    err = capsys.readouterr().err
    assert "rac sim: crashed" in err and "fault_drop" in err and "stop" in err


# -- no faults ----------------------------------------------------------------------------


def test_an_idle_injector_changes_nothing() -> None:
    plain_node, plain, _ = setup(None)
    node, side, inj = setup(["drop:p=1,at=10", "freeze:at=10"])
    run(plain_node, plain, 120)
    run(node, side, 120)
    assert [(r.name, r.counter, r.signals) for r in side.all()] == [
        (r.name, r.counter, r.signals) for r in plain.all()]
    assert inj is not None and inj.active() == [] and node.stats()["fault_drop"] == 0
    assert all(r.ok for r in side.all())


# -- bus faults ---------------------------------------------------------------------------


def test_drop_a_fraction_of_frames_within_binomial_tolerance() -> None:
    n, p = 2000, 0.2
    node, side, _ = setup(["drop:p=0.2,frame=POS_FB"], seed=7)
    run(node, side, n)
    got = len(side.all("POS_FB"))
    sigma = math.sqrt(n * p * (1 - p))
    assert abs((n - got) - n * p) < 4 * sigma
    assert node.stats()["fault_drop"] == n - got
    assert len(side.all("PRES_FB")) == n  # only POS_FB was chosen
    assert all(r.signals["fault_bus"] == 1 for r in side.all("SIM_STATUS"))
    assert {r.status for r in side.all("POS_FB")} <= {Status.OK, Status.COUNTER_JUMP}
    again, side2, _ = setup(["drop:p=0.2,frame=POS_FB"], seed=7)
    run(again, side2, n)
    assert [r.counter for r in side2.all("POS_FB")] == [r.counter for r in side.all("POS_FB")]


def test_drop_only_inside_its_window() -> None:
    node, side, _ = setup(["drop:p=1,at=0.010,duration=0.005"])
    run(node, side, 30)
    counts = [len(t) for t in per_tick(side, "POS_FB")]
    assert counts == [1] * 10 + [0] * 5 + [1] * 15


def test_delay_shifts_samples_by_n_ticks() -> None:
    plain_node, plain, _ = setup(None)
    node, side, _ = setup(["delay:ticks=3"])
    run(plain_node, plain, 60)
    run(node, side, 60)
    want = [t[0].signals["position"] for t in per_tick(plain, "POS_FB")]
    got = per_tick(side, "POS_FB")
    assert [len(t) for t in got[:3]] == [0, 0, 0]
    assert [t[0].signals["position"] for t in got[3:]] == want[:57]
    assert max(want) - min(want) > 1e-5  # the piston moved: the shift is visible
    assert all(r.ok for r in side.all())  # late but in order: counters continue


def test_jitter_holds_frames_between_n_and_n_plus_jitter_ticks_in_order() -> None:
    node, side, inj = setup(["delay:ticks=1,jitter=3,frame=POS_FB"], seed=3)
    run(node, side, 300)
    arrivals = [k for k, t in enumerate(per_tick(side, "POS_FB")) for _ in t]
    delays = [k - i for i, k in enumerate(arrivals)]  # the i-th received is sample i (in order)
    assert min(delays) >= 1 and max(delays) <= 4 and len(set(delays)) > 1
    assert all(r.ok for r in side.all("POS_FB"))
    assert inj is not None and len(arrivals) + inj.stats()["fault_delayed_pending"] == 300


def test_duplicate_frames_are_seen_as_counter_repeat() -> None:
    node, side, _ = setup(["duplicate:frame=POS_FB"])
    run(node, side, 20)
    for t in per_tick(side, "POS_FB"):
        assert [r.status for r in t] == [Status.OK, Status.COUNTER_REPEAT]
        assert t[0].counter == t[1].counter and t[0].signals == t[1].signals
    assert all(r.ok for r in side.all("PRES_FB"))


def test_corrupt_bytes_are_seen_as_crc_errors() -> None:
    node, side, _ = setup(["corrupt:frame=PRES_FB"], seed=1)
    run(node, side, 50)
    assert [r.status for r in side.all("PRES_FB")] == [Status.CRC_ERROR] * 50
    assert all(r.ok for r in side.all("POS_FB"))
    assert node.stats()["fault_corrupt"] == 50


def test_truncated_frames_are_seen_as_wrong_length() -> None:
    node, side, _ = setup(["truncate:frame=POS_FB+PRES_FB,p=0.5"], seed=2)
    run(node, side, 100)
    statuses = [r.status for r in side.all("POS_FB") + side.all("PRES_FB")]
    bad = statuses.count(Status.WRONG_LENGTH)
    assert bad == node.stats()["fault_truncate"] and 60 < bad < 140
    assert set(statuses) <= {Status.OK, Status.WRONG_LENGTH, Status.COUNTER_JUMP}


def test_unknown_ids_are_seen_as_unknown_id() -> None:
    node, side, _ = setup(["unknown:id=0x7F0,every=10"])
    run(node, side, 100)
    unknown = [r for r in side.all() if r.status is Status.UNKNOWN_ID]
    assert len(unknown) == 10 and {r.frame_id for r in unknown} == {0x7F0}
    assert all(r.ok for r in side.all() if r.name)


def test_flood_is_bounded_per_tick_and_the_feedback_still_goes_out() -> None:
    node, side, _ = setup(["flood:n=5,at=0.01,duration=0.01"])
    run(node, side, 40)
    junk = [[r for r in t if r.status is Status.UNKNOWN_ID] for t in side.ticks]
    assert [len(t) for t in junk] == [0] * 10 + [5] * 10 + [0] * 20
    assert {r.frame_id for t in junk for r in t} == {0x001}  # above every DBC frame
    assert len(side.all("POS_FB")) == 40 and node.commands_ok == 40


def test_stop_goes_silent_like_a_crash() -> None:
    node, side, inj = setup(["stop:at=0.05"])
    run(node, side, 80)
    assert [len(t) for t in side.ticks[50:]] == [0] * 30
    assert all(len(t) >= 2 for t in side.ticks[:50])
    assert inj is not None and inj.stats()["fault_swallowed"] > 60 and node.crashed
    vc = VirtualClock()
    node, side, _ = setup(["stop:at=0.02"], clock=vc, sleep=vc.sleep, spin_s=0.0)
    assert node.run(max_ticks=1000) == "crashed" and node.ticks == 21
    assert len(side.collect()) > 0 and side.collect() == []


# -- sensor faults ------------------------------------------------------------------------


def test_freeze_holds_the_value_while_the_counter_advances() -> None:
    node, side, _ = setup(["freeze:sensor=position,at=0.02"])
    run(node, side, 201)
    pos = side.all("POS_FB")
    frozen = {r.signals["position"] for r in pos[20:]}
    assert frozen == {pos[19].signals["position"]}
    assert abs(node.plant.truth().y - pos[19].signals["position"]) > 1e-5  # the piston moved
    assert [r.counter for r in pos] == [k % 16 for k in range(201)] and all(r.ok for r in pos)
    pres = side.all("PRES_FB")
    assert len({r.signals["p1"] for r in pres[20:]}) > 1  # pressures still live
    flags = [(r.signals["fault_pos_sensor"], r.signals["fault_pres_sensor"])
             for r in side.all("SIM_STATUS")]
    assert flags == [(0, 0), (1, 0), (1, 0)]  # t = 0, 0.1, 0.2 s


def test_freeze_pressures() -> None:
    node, side, _ = setup(["freeze:sensor=pressure,at=0.005"])
    run(node, side, 40)
    pres = side.all("PRES_FB")
    assert len({(r.signals["p1"], r.signals["p2"]) for r in pres[5:]}) == 1
    assert len({r.signals["p1"] for r in pres[:6]}) > 1


def test_spike_offsets_exactly_one_sample() -> None:
    plain_node, plain, _ = setup(None)
    node, side, _ = setup(["spike:sensor=p1,offset=5e6,at=0.03"])
    run(plain_node, plain, 60)
    run(node, side, 60)
    want = [r.signals["p1"] for r in plain.all("PRES_FB")]
    got = [r.signals["p1"] for r in side.all("PRES_FB")]
    diff = [g - w for g, w in zip(got, want, strict=True)]
    assert [k for k, d in enumerate(diff) if d != 0.0] == [30]
    assert diff[30] == pytest.approx(5e6, abs=1e3)
    assert node.faults is not None and node.faults.active() == []  # over after its sample
    pos_want = [r.signals["position"] for r in plain.all("POS_FB")]
    assert [r.signals["position"] for r in side.all("POS_FB")] == pos_want


# -- plant faults -------------------------------------------------------------------------


def test_beta_drop_changes_the_plant_raises_and_clears_the_flag() -> None:
    node, side, _ = setup(["beta:fraction=0.3,at=0.05,duration=0.1"], kind="full")
    beta = node.plant.params.beta
    run(node, side, 50)
    assert node.plant.params.beta == beta
    run_more(node, side, 50, 100)
    assert node.plant.params.beta == pytest.approx(0.3 * beta)
    assert node.changed_params == {"beta": pytest.approx(0.3 * beta)}
    run_more(node, side, 100, 201)
    assert node.plant.params.beta == beta and node.changed_params == {}
    assert [r.signals["fault_beta"] for r in side.all("SIM_STATUS")] == [0, 1, 0]


def test_supply_loss_sets_a_low_supply_and_the_flag() -> None:
    node, side, _ = setup(["supply:pressure=5e5,at=0.0"])
    run(node, side, 101)
    assert node.plant.params.ps_nominal == 5e5
    assert all(r.signals["fault_supply"] == 1 for r in side.all("SIM_STATUS"))
    node2, side2, _ = setup(["supply:fraction=0.1"], kind="full")
    p0 = make_plant("full").params.ps_nominal
    run(node2, side2, 1)
    assert node2.plant.params.ps_nominal == pytest.approx(0.1 * p0)


def run_more(node: SimNode, side: Side, k0: int, k1: int, u: float = 2.0) -> None:
    for k in range(k0, k1):
        side.bus.send(side.codec.encode_valve_command(u))
        node.realtime_tick(k * DT)
        side.collect()


# -- the rogue node -----------------------------------------------------------------------


@pytest.mark.parametrize("offset", [0, 3, 5, 8, 13, 14, 15])
def test_rogue_valve_commands_are_rejected_and_the_controller_keeps_acting(offset: int) -> None:
    node, side, inj = setup([f"rogue:u=-9.5,counter={offset},at=0.005"], rogue=True)
    applied = []
    for k in range(200):
        side.bus.send(side.codec.encode_valve_command(1.0 + 1e-3 * k))
        node.realtime_tick(k * DT)
        applied.append(node.command)
        side.collect()
    assert applied == [pytest.approx(1.0 + 1e-3 * k) for k in range(200)]
    assert node.commands_ok == 200
    assert inj is not None and inj.rogue_sent == 195
    rejected = node.commands_rejected
    assert sum(rejected.values()) == 194  # the last one is still queued
    assert set(rejected) <= {Status.COUNTER_REPEAT, Status.COUNTER_JUMP}
    assert all(r.signals["fault_bus"] == 1 for r in side.all("SIM_STATUS")[1:])


def test_the_rogue_handle_does_not_pile_up_the_frames_it_hears() -> None:
    node, side, inj = setup(["rogue:u=-9.5,every=5"], rogue=True)
    for k in range(500):
        side.bus.send(side.codec.encode_valve_command(1.0))
        node.realtime_tick(k * DT)
        side.collect()
    assert inj is not None and inj.rogue_sent == 100
    assert inj.rogue_bus.queue.qsize() < 5 * 4  # at most one "every" worth of frames


def test_after_the_controller_goes_quiet_the_watchdog_still_wins_over_a_short_silence() -> None:
    """One missed controller frame does not hand the valve to the rogue."""
    node, side, _ = setup(["rogue:u=-9.5,counter=8"], rogue=True)
    for k in range(60):
        if k != 30:
            side.bus.send(side.codec.encode_valve_command(1.0))
        else:
            side.codec.encode_valve_command(1.0)  # lost on its way
        node.realtime_tick(k * DT)
        assert node.held == 1.0
    assert node.commands_ok == 59


def test_known_limit_a_rogue_just_ahead_of_the_controller_wins() -> None:
    """Documented in docs/faults.md: counters cannot tell a stream 1..max-delta ahead."""
    node, side, _ = setup(["rogue:u=-9.5,counter=1"], rogue=True)
    run(node, side, 20, u=1.0)
    assert node.command == -9.5 and node.commands_rejected_total == 19


# -- lockstep and config ------------------------------------------------------------------


def test_lockstep_stop_returns_without_waiting() -> None:
    node, side, _ = setup(["stop:at=0.0"], mode="lockstep", resend_s=0.01)
    assert node.run(max_ticks=10) == "crashed" and node.ticks == 0
    assert side.collect() == []


def test_lockstep_duplicate_still_steps_on_the_matching_command() -> None:
    node, side, _ = setup(["duplicate:frame=POS_FB"], mode="lockstep", resend_s=0.01)
    pos: list[Decoded] = []

    def answer() -> bool:
        frames = side.collect()
        pos.extend(r for r in frames if r.name == "POS_FB")
        if frames:
            side.bus.send(side.codec.encode_valve_command(1.0, fb_counter=pos[-1].counter))
        return False

    for _ in range(5):
        assert node.lockstep_tick(answer)
    assert node.ticks == 5 and node.commands_ok == 5
    assert [r.status for r in pos] == [Status.OK, Status.COUNTER_REPEAT] * 5


def test_fault_specs_from_a_config_table() -> None:
    specs = from_config([{"name": "drop", "p": 0.05}, {"name": "stop", "at": 2.0}])
    assert specs == [parse_fault("drop:p=0.05"), parse_fault("stop:at=2")]
    with pytest.raises(FaultSpecError, match="name"):
        from_config([{"p": 0.1}])
    with pytest.raises(FaultSpecError, match="drop"):
        from_config([{"name": "drop", "p": "a lot"}])


def test_frames_after_a_delay_window_queue_behind_the_held_ones() -> None:
    node, side, inj = setup(["delay:ticks=5,at=0.01,duration=0.01"])
    run(node, side, 60)
    pos = side.all("POS_FB")
    assert len(pos) == 60 and all(r.ok for r in pos)  # every frame, in order
    assert [len(t) for t in per_tick(side, "POS_FB")][8:17] == [1, 1, 0, 0, 0, 0, 0, 1, 1]
    assert inj is not None and inj.stats()["fault_delayed_pending"] == 0


def test_the_injector_works_through_its_port_alone() -> None:
    """FaultPort is all the injector uses of a node: a stand-in without SimNode's insides."""
    import can

    class Port:
        def __init__(self) -> None:
            self.codec = Codec.load()
            self.dt = 1e-3
            self.plant = make_plant("full")
            self.expected_fb = -1
            self.accepted_counter = 5
            self.sent: list[can.Message] = []
            self.params: dict[str, float] = {}

        def transmit(self, msg: can.Message) -> None:
            self.sent.append(msg)

        def set_param(self, name: str, value: float) -> None:
            self.params[name] = value

    port = Port()
    faults = FaultInjector(["drop:p=1.0,frame=POS_FB", "supply:fraction=0.5,at=0.002"])
    faults.bind(port)
    pos, pres = port.codec.encode_position(0.01), port.codec.encode_pressures(3e6, 3e6, 7e6)
    for k in range(3):
        faults.update(k)
        faults.publish(k)
        faults.send(pos)
        faults.send(pres)
    assert port.sent == [pres] * 3  # every POS_FB dropped, the rest through transmit
    assert port.params == {"ps_nominal": 0.5 * port.plant.params.ps_nominal}
    assert faults.stats()["fault_drop"] == 3
