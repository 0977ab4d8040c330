"""The simulator node over python-can's in-process `virtual` bus.

Lockstep: a scripted controller thread closes a loop over the bus (commands carry the
``fb_counter`` of the feedback they answer); the positions it received must equal an offline
plant stepped with the same commands. The other tests drive the node's tick core directly in
one thread (the virtual bus delivers on ``send``), realtime in virtual time. No test asserts
timing.
"""

from __future__ import annotations

import math
import os
import threading
import time
import uuid
from array import array
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import pytest

from canbus.clock import VirtualClock
from canbus.receive import drain
from dbc.codec import Codec
from dbc.enums import PlantModel, SensorStatus, Status, ValveMode
from dbc.receiver import Decoded
from sim_bus.fault_flags import fault_flag
from sim_bus.node import SimNode
from sim_bus.params import ParamError
from sim_bus.plant import make_plant
from tests.support.vbus import open_virtual

DT = 1e-3
POS_TOL = 0.5e-7 + 1e-12  # half the POS_FB step (0.1 um)
PRES_TOL = 500.0 + 1e-6  # half the PRES_FB step (1000 Pa)
ROOT = Path(__file__).resolve().parents[2]




@pytest.fixture
def channel() -> str:
    return f"test-node-{uuid.uuid4().hex[:8]}"



class Ctrl:
    """The controller's side: its own codec, receiver and bus."""

    def __init__(self, channel: str) -> None:
        self.codec = Codec.load()
        self.rx = self.codec.receiver()
        self.bus = open_virtual(channel)
        self.own = self.codec.ids_sent_by("CONTROLLER")

    def send(self, u: float, fb_counter: int = 0, **kw: Any) -> can.Message:
        msg = self.codec.encode_valve_command(u, fb_counter=fb_counter, **kw)
        self.bus.send(msg)
        return msg

    def frames(self) -> list[Decoded]:
        """Every queued feedback frame, decoded (all must pass the E2E checks)."""
        out = [self.rx.decode(m) for m in drain(self.bus, self.own, limit=100_000)]
        assert all(r.ok for r in out), out
        return out


def make_node(channel: str, mode: str = "realtime", kind: str = "control", seed: int = 0,
              **kw: Any) -> SimNode:
    bus = open_virtual(channel, receive_own_messages=kw.pop("echo", False))
    return SimNode(bus, make_plant(kind, seed=seed), Codec.load(), mode=mode, dt=DT, **kw)


def named(frames: list[Decoded], name: str) -> list[Decoded]:
    return [r for r in frames if r.name == name]


def offline_feedback(commands: list[float], kind: str = "control", seed: int = 0
                     ) -> list[tuple[float, float, float, float, float]]:
    """measure() at each tick of a plant stepped with ``commands`` (as bench/offline.py)."""
    plant = make_plant(kind, seed=seed)
    out = []
    for u in commands:
        out.append(plant.measure())
        plant.step(u, DT)
    return out


def assert_feedback_equal(got: tuple[float, ...], want: tuple[float, ...]) -> None:
    assert abs(got[0] - want[0]) <= POS_TOL
    for g, w in zip(got[1:], want[1:], strict=True):
        assert abs(g - w) <= PRES_TOL


# -- lockstep ---------------------------------------------------------------------------------


def test_lockstep_closed_loop_over_the_bus_matches_the_offline_plant(channel: str) -> None:
    """One plant step per matching command; wrong fb_counters ignored; a silence re-sent."""
    n_ticks, skip_tick = 60, 10
    node = make_node(channel, "lockstep", resend_s=0.1)
    ctrl = Ctrl(channel)
    runner = threading.Thread(target=node.run, kwargs={"max_ticks": n_ticks}, daemon=True)
    runner.start()

    # the controller's side of the protocol: a feedback pair is the tick after the last one,
    # unless a SIM_STATUS came before it (its cycle, or a re-send): then its sim_time's tick
    ticks: dict[int, dict[str, Any]] = {}  # tick -> first copy of that tick's values
    copies: dict[int, list[tuple[int, tuple[float, ...]]]] = {}  # every (POS counter, values)
    applied: list[float] = []  # the command each tick was answered with (decoded)
    wrong = 0
    cur: dict[str, Any] = {}
    last_tick = -1
    last_u = 0.0
    skipped = False
    give_up = time.monotonic() + 60.0  # a hang guard, not a timing assertion
    while len(applied) < n_ticks:
        assert time.monotonic() < give_up, f"no progress after {len(applied)} ticks"
        msg = ctrl.bus.recv(5.0)
        assert msg is not None, "the simulator went silent"
        r = ctrl.rx.decode(msg)
        assert r.ok, r
        s = r.signals
        if r.name == "SIM_STATUS":
            cur["tick"] = round(s["sim_time"] / DT)
        elif r.name == "PRES_TANK_FB":
            cur["pt"] = s["pt"]
        elif r.name == "PRES_FB":  # sent first: POS_FB's tag covers it (docs/safety.md)
            cur["p"] = (s["p1"], s["p2"], s["ps"])
        elif r.name == "POS_FB":
            cur["counter"] = r.counter
            kt = cur.pop("tick", last_tick + 1)
            values = (s["position"], *cur["p"], cur.get("pt", math.nan))
            copies.setdefault(kt, []).append((cur["counter"], values))
            ticks.setdefault(kt, {"values": values})
            if kt == last_tick:  # a re-sent tick: answer again, with the new counter, no step
                ctrl.send(last_u, cur["counter"])
                continue
            k = len(applied)
            if k == skip_tick and not skipped:
                skipped = True  # stay silent: the simulator must re-send this tick
                continue
            if k % 7 == 3:  # a command for another POS_FB first: must be ignored
                ctrl.send(-9.0, (cur["counter"] + 5) % 16)
                wrong += 1
            u = max(-10.0, min(10.0, 400.0 * (2e-3 * math.sin(0.2 * k) - values[0])))
            sent = ctrl.send(u, cur["counter"])
            applied.append(ctrl.codec.receiver().decode(sent).signals["command"])
            last_tick, last_u = kt, u
    runner.join(5.0)
    assert not runner.is_alive()

    assert node.ticks == n_ticks and node.plant.t == pytest.approx(n_ticks * DT)
    assert node.commands_stale >= wrong > 0  # re-sends may add stale answers, never steps
    assert node.commands_rejected == {}
    assert node.resends >= 1
    times = sorted(ticks)
    assert times == list(range(n_ticks))
    want = offline_feedback(applied)
    for k, t in enumerate(times):
        got = ticks[t]["values"]
        assert_feedback_equal((*got[:4], want[k][4]), want[k])
        if k % 10 == 0:  # PRES_TANK_FB on its DBC decimation (10 ms)
            assert abs(got[4] - want[k][4]) <= PRES_TOL
    y = [ticks[t]["values"][0] for t in times]
    assert max(y) - min(y) > 1e-5  # the loop moved the piston
    resent = copies[times[skip_tick]]
    assert len(resent) >= 2
    assert len({c for c, _ in resent}) == len(resent)  # new alive counters ...
    assert all(v == resent[0][1] for _, v in resent)  # ... same values


def test_lockstep_steps_only_on_the_fb_counter_of_the_last_pos_fb(channel: str) -> None:
    """Single thread: answers are queued before the simulator waits for them."""
    node = make_node(channel, "lockstep", resend_s=0.02)
    ctrl = Ctrl(channel)
    c0 = node.codec.next_counter("POS_FB")  # the POS_FB of tick 0 will carry it
    ctrl.send(4.0, (c0 + 1) % 16)  # answers a POS_FB not sent yet: stale

    def on_wait() -> bool:
        if node.resends == 1 and node.commands_ok == 0 and node.commands_stale == 1:
            ctrl.send(4.0, c0)  # answers the first copy: stale after the re-send
            ctrl.send(2.0, (c0 + 1) % 16)  # answers the re-sent POS_FB
        return False

    assert node.lockstep_tick(on_wait)
    assert (node.ticks, node.commands_ok, node.commands_stale, node.resends) == (1, 1, 2, 1)
    assert node.command == 2.0 and node.plant.t == pytest.approx(DT)
    frames = ctrl.frames()
    # PRES_FB first: with SecOC POS_FB's tag covers it (docs/safety.md)
    assert [r.name for r in frames] == ["SIM_STATUS", "PRES_TANK_FB", "PRES_FB", "POS_FB"] * 2
    status, pos, pres = (named(frames, n) for n in ("SIM_STATUS", "POS_FB", "PRES_FB"))
    assert [r.signals["sim_time"] for r in status] == [0.0, 0.0]
    assert [r.counter for r in pos] == [c0, (c0 + 1) % 16]
    assert pos[0].signals == pos[1].signals and pres[0].signals == pres[1].signals

    # tick 1: no SIM_STATUS (not on its cycle, not a re-send); a stop request while waiting
    # returns without stepping
    assert not node.lockstep_tick(lambda: True)
    assert node.ticks == 1 and node.plant.t == pytest.approx(DT)
    assert [r.name for r in ctrl.frames()] == ["PRES_FB", "POS_FB"]


def test_lockstep_spin_takes_the_answer_and_still_sees_a_stop(channel: str, monkeypatch) -> None:
    """lockstep_spin_s > 0 in a pinned process: the wait polls first; the same protocol."""
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0})  # pinned to CPU 0
    node = make_node(channel, "lockstep", resend_s=0.5, lockstep_spin_s=0.002, echo=True)
    assert node.lockstep_spin.spin_s == 0.002
    ctrl = Ctrl(channel)
    c0 = node.codec.next_counter("POS_FB")
    ctrl.send(3.0, c0)  # queued before the wait: the first polls find it
    assert node.lockstep_tick()
    assert (node.ticks, node.commands_ok, node.command) == (1, 1, 3.0)
    assert node.lockstep_spin.hits >= 1
    waits = []

    def stop_after_one_wait() -> bool:  # no answer: the wait spins, blocks, then sees this
        waits.append(None)
        return len(waits) > 1

    assert not node.lockstep_tick(stop_after_one_wait)
    assert node.ticks == 1 and node.resends == 0
    with pytest.raises(ValueError, match="lockstep_spin_s"):
        make_node(channel, "lockstep", lockstep_spin_s=-1e-3)


def drive(node: SimNode, ctrl: Ctrl, commands: list[float], **kw: Any) -> list[Decoded]:
    """Step ``node`` once per command (lockstep: answered in advance); the frames it sent."""
    frames: list[Decoded] = []
    for k, u in enumerate(commands):
        ctrl.send(u, node.codec.next_counter("POS_FB"), **kw)
        if node.lockstep:
            assert node.lockstep_tick()
        else:
            node.realtime_tick(k * DT)
        frames += ctrl.frames()
    return frames


@pytest.mark.parametrize("mode", ["realtime", "lockstep"])
def test_sensor_delay_shifts_the_feedback_by_whole_ticks(mode: str) -> None:
    commands = [3.0 * math.sin(0.3 * k) for k in range(40)]
    got = {}
    for delay in (0.0, 3e-3):
        channel = f"test-node-delay-{uuid.uuid4().hex[:8]}"
        node = make_node(channel, mode, sensor_delay_s=delay)
        ctrl = Ctrl(channel)
        assert node.delay_ticks == round(delay / DT)
        frames = drive(node, ctrl, commands)
        pos = named(frames, "POS_FB")
        pres = named(frames, "PRES_FB")
        got[delay] = [(p.signals["position"], q.signals["p1"], q.signals["p2"], q.signals["ps"])
                      for p, q in zip(pos, pres, strict=True)]
    prompt, late = got[0.0], got[3e-3]
    assert len(prompt) == len(late) == len(commands)
    assert late[:3] == [prompt[0]] * 3  # the first sample until the ring has filled
    assert late[3:] == prompt[:-3]
    assert len(set(prompt)) > 30  # the feedback does change from tick to tick


def test_lockstep_needs_dt_on_the_sim_time_grid(channel: str) -> None:
    with pytest.raises(ValueError, match="sim_time"):
        SimNode(open_virtual(channel), make_plant("control"), Codec.load(), mode="lockstep",
                dt=0.5e-3)
    SimNode(open_virtual(channel), make_plant("control"), Codec.load(), dt=0.5e-3)  # realtime


# -- realtime ---------------------------------------------------------------------------------


def test_realtime_feedback_matches_the_offline_plant_and_the_command_is_held(channel: str) -> None:
    node = make_node(channel, kind="full", seed=3)
    ctrl = Ctrl(channel)
    commands = [2.0 if k < 20 else -1.5 for k in range(50)]
    sent = {k: u for k, u in enumerate(commands) if k % 5 == 0}  # a command every 5th tick
    frames: list[Decoded] = []
    for k in range(len(commands)):
        if k in sent:
            ctrl.send(sent[k])
        node.realtime_tick(k * DT)
        frames += ctrl.frames()
    held = [sent[k - k % 5] for k in range(len(commands))]  # ZOH between commands
    pos, pres = named(frames, "POS_FB"), named(frames, "PRES_FB")
    want = offline_feedback(held, "full", seed=3)
    for p, q, w in zip(pos, pres, want, strict=True):
        got = (p.signals["position"], q.signals["p1"], q.signals["p2"], q.signals["ps"])
        assert_feedback_equal(got, w[:4])
    assert node.commands_ok == len(sent) and node.watchdog_trips == 0


def test_fb_counter_gives_the_realtime_loop_latency(channel: str) -> None:
    node = make_node(channel)
    ctrl = Ctrl(channel)
    for k in range(40):
        node.realtime_tick(k * DT)
        pos = named(ctrl.frames(), "POS_FB")[-1]
        if k % 2 == 0:
            ctrl.send(1.0, pos.counter)  # answered before the next tick: 1 tick old there
    assert node.commands_ok == 20
    assert node.command_age_ticks == 1 and node.max_command_age_ticks == 1


def test_watchdog_drives_the_valve_to_zero_when_commands_stop(channel: str) -> None:
    node = make_node(channel, valve_watchdog_s=0.05)
    ctrl = Ctrl(channel)
    applied = []
    for k in range(200):
        if k < 30 or k >= 150:
            ctrl.send(3.0)
        node.realtime_tick(k * DT)
        applied.append(node.command)
    assert applied[:70] == [3.0] * 70  # 40 ms without a command: still held
    assert applied[90:150] == [0.0] * 60  # 60 ms without: the valve is at 0 V
    assert applied[150:] == [3.0] * 50  # and follows again
    assert node.watchdog_trips == 1
    assert node.plant.truth().spool == 3.0  # control model: spool == command


def test_no_command_yet_means_zero_volts_without_a_trip(channel: str) -> None:
    node = make_node(channel)
    for k in range(100):
        node.realtime_tick(k * DT)
    assert node.command == 0.0 and node.watchdog_trips == 0 and node.commands_ok == 0


@pytest.mark.parametrize(
    ("kw", "volts"),
    [
        ({}, 5.0),
        ({"enable": False}, 0.0),
        ({"mode": ValveMode.HOLD}, 0.0),
        ({"mode": ValveMode.FAILSAFE}, 0.0),
    ],
)
def test_enable_and_mode_decide_the_valve_voltage(channel: str, kw: dict, volts: float) -> None:
    node = make_node(channel)
    ctrl = Ctrl(channel)
    ctrl.send(5.0, **kw)
    node.realtime_tick(0.0)
    assert node.commands_ok == 1 and node.command == volts


def test_invalid_commands_are_rejected_and_counted(channel: str) -> None:
    node = make_node(channel)
    ctrl = Ctrl(channel)
    t = 0.0

    def tick() -> None:
        nonlocal t
        node.realtime_tick(t)
        t += DT

    ctrl.send(1.0)
    tick()
    assert node.command == 1.0
    good = ctrl.codec.encode_valve_command(-7.0)
    bad_crc = bytearray(good.data)
    bad_crc[2] ^= 0x01  # one flipped bit of the command
    ctrl.bus.send(can.Message(arbitration_id=good.arbitration_id, is_extended_id=False,
                              data=bad_crc))
    ctrl.bus.send(can.Message(arbitration_id=good.arbitration_id, is_extended_id=False,
                              data=good.data[:4], check=False))
    tick()
    ctrl.bus.send(good)  # counter 1 follows 0: accepted
    ctrl.bus.send(good)  # the same frame again: COUNTER_REPEAT
    tick()
    assert node.command == -7.0
    for _ in range(4):
        ctrl.codec.encode_valve_command(6.0)  # four frames lost: a counter jump
    ctrl.send(6.0)
    tick()
    assert node.command == -7.0
    assert node.commands_rejected == {Status.CRC_ERROR: 1, Status.WRONG_LENGTH: 1,
                                      Status.COUNTER_REPEAT: 1, Status.COUNTER_JUMP: 1}
    assert node.commands_rejected_total == 4 and node.commands_ok == 2
    ctrl.send(6.0)  # the receiver resynchronised on the jump
    tick()
    assert node.command == 6.0 and node.stats()["rejected_CRC_ERROR"] == 1


def test_frames_from_other_ids_are_ignored(channel: str) -> None:
    node = make_node(channel)
    ctrl = Ctrl(channel)
    rogue = Codec.load()  # another node on the bus, with its own counters
    valve = rogue.encode_valve_command(8.0)
    for msg in (
        rogue.encode("CTRL_TELEM_TRACK", {"tracking_error": 0.0, "sigma": 0.0}),  # not for us
        can.Message(arbitration_id=0x7FF, is_extended_id=False, data=valve.data),  # unknown ID
        can.Message(arbitration_id=valve.arbitration_id, is_extended_id=True, data=valve.data),
        can.Message(arbitration_id=valve.arbitration_id + 1, is_extended_id=False,
                    data=valve.data),  # next to VALVE_CMD, not in the DBC
    ):
        ctrl.bus.send(msg)
    node.realtime_tick(0.0)
    assert node.frames_ignored == 4 and node.rx_frames == 4
    assert node.commands_ok == 0 and node.commands_rejected == {} and node.command == 0.0
    ctrl.bus.send(rogue.encode("CTRL_STATUS", {"state": 3, "fault_code": 0, "overrun_count": 0,
                                               "rx_error_count": 0}))
    node.realtime_tick(DT)
    assert node.controller_state == 3 and node.frames_ignored == 4


def test_own_echoes_are_ignored(channel: str) -> None:
    node = make_node(channel, echo=True)  # the bus hands every sent frame back (udp_multicast)
    ctrl = Ctrl(channel)
    for k in range(30):
        ctrl.send(1.0)
        node.realtime_tick(k * DT)
    assert node.tx_frames > 60 and node.rx_frames == 30 and node.frames_ignored == 0
    assert node.commands_ok == 30
    left = list(iter(lambda: node.bus.recv(0.0), None))  # the echoes of the last tick
    assert left and {m.arbitration_id for m in left} <= node.codec.ids_sent_by("SIMULATOR")


# -- run(), counters, status, parameters ----------------------------------------------------


def count_by_name(frames: list[Decoded]) -> dict[str, int]:
    out: dict[str, int] = {}
    for r in frames:
        out[r.name] = out.get(r.name, 0) + 1
    return out


def test_realtime_run_in_virtual_time_sends_at_the_dbc_cycle_times(channel: str) -> None:
    vc = VirtualClock()
    node = make_node(channel, clock=vc, sleep=vc.sleep, spin_s=0.0)
    ctrl = Ctrl(channel)
    assert node.run(max_ticks=200) == "done"
    frames = ctrl.frames()
    codec = ctrl.codec
    assert count_by_name(frames) == {
        name: round(200 * DT / codec.frame(name).cycle_time)
        for name in ("POS_FB", "PRES_FB", "PRES_TANK_FB", "SIM_STATUS")
    }  # 200, 200, 20, 2
    status = named(frames, "SIM_STATUS")
    assert [r.signals["sim_time"] for r in status] == [0.0, 0.1]
    assert status[0].signals["plant_model"] == PlantModel.CONTROL_MODEL
    assert all(r.signals["pos_status"] == SensorStatus.OK for r in named(frames, "POS_FB"))
    assert node.overruns == 0 and vc.t == pytest.approx(199 * DT)
    assert node.run(duration_s=0.05) == "done" and node.ticks == 200  # limit already reached


def stalling_sleep(vc: VirtualClock, at_call: int, late_s: float,
                   then: Callable[[int], None] = lambda calls: None) -> Callable[[float], None]:
    """The node's sleep on ``vc``: call ``at_call`` wakes ``late_s`` late; ``then(calls)``
    after every call."""
    calls = 0

    def sleep(s: float) -> None:
        nonlocal calls
        calls += 1
        vc.sleep(s)
        if calls == at_call:
            vc.advance(late_s)
        then(calls)

    return sleep


def test_realtime_run_counts_overruns_and_stops_on_request(channel: str) -> None:
    vc = VirtualClock()
    stop = threading.Event()
    # woke 3.5 ms late at the 20th sleep: three deadlines are gone; a stop at the 60th
    sleep = stalling_sleep(vc, 20, 3.5e-3, lambda calls: stop.set() if calls == 60 else None)
    node = make_node(channel, clock=vc, sleep=sleep, spin_s=0.0)
    assert node.run(stop_event=stop) == "stopped"
    assert node.overruns == 3 and node.max_lateness == pytest.approx(0.5e-3)
    # 61 executed ticks (the 61st saw the stop), and the plant kept time with the clock over
    # the three skipped ones (integrated, not published)
    assert node.ticks == 64 and node.ticks_caught_up == 3
    assert node.stats()["overruns"] == 3 and node.stats()["ticks_caught_up"] == 3


def test_a_stall_near_the_end_does_not_run_past_the_limit(channel: str) -> None:
    vc = VirtualClock()
    sleep = stalling_sleep(vc, 8, 5.5e-3)  # five deadlines gone, near the end of the run
    node = make_node(channel, clock=vc, sleep=sleep, spin_s=0.0)
    assert node.run(max_ticks=10) == "done"
    assert node.ticks == 10 and 1 <= node.ticks_caught_up < 5  # capped below the 5 missed


def test_the_truth_trace_holds_the_true_position_of_each_sample_measured(channel: str) -> None:
    """`rac demo` pairs its log with it: one entry per real-time tick (a stall's caught-up
    ticks measure nothing), the plant's true position at the sample it publishes."""
    node = make_node(channel, kind="full", seed=3)
    ctrl = Ctrl(channel)
    ctrl.send(2.0)
    node.realtime_tick(0.0)
    assert node.truth_trace is None  # kept only when asked for
    node.truth_trace = array("d")
    frames: list[Decoded] = ctrl.frames()
    for k in (1, 2, 6, 7):  # 3 ticks missed before 6: caught up, then the sample
        node.realtime_tick(k * DT)
        frames += ctrl.frames()
    measured = [p.signals["position"] for p in named(frames, "POS_FB")][1:]
    assert len(node.truth_trace) == len(measured) == 4
    resolution = node.plant.params.sensors.position_resolution  # no position noise here
    for true, seen in zip(node.truth_trace, measured, strict=True):
        assert abs(true - seen) <= resolution / 2 + POS_TOL
    assert node.truth_trace[-1] - node.truth_trace[0] > 100 * resolution  # 2 V: it moves


def test_after_a_stall_the_plant_integrates_the_missed_ticks_with_the_held_command(
        channel: str) -> None:
    node = make_node(channel, kind="full", seed=3)
    ctrl = Ctrl(channel)
    ctrl.send(2.0)
    node.realtime_tick(0.0)
    frames = ctrl.frames()
    node.realtime_tick(5 * DT)  # 4 ticks missed: 5 plant steps in all before this sample
    frames += ctrl.frames()
    node.realtime_tick(6 * DT)
    frames += ctrl.frames()
    pos = named(frames, "POS_FB")
    assert len(pos) == 3 and node.ticks == 7 and node.ticks_caught_up == 4
    want = offline_feedback([2.0] * 7, "full", seed=3)
    for p, w in zip(pos, (want[0], want[5], want[6]), strict=True):
        assert abs(p.signals["position"] - w[0]) <= POS_TOL
    frozen = offline_feedback([2.0] * 2, "full", seed=3)[1][0]  # no catch-up: one step only
    assert abs(pos[1].signals["position"] - frozen) > 100 * POS_TOL


def test_missed_ticks_are_counted_on_the_tick_grid_not_per_gap(channel: str) -> None:
    node = make_node(channel)
    for now in (0.0, DT, 3.6 * DT, 4.05 * DT):  # tick 2 missed; tick 3 woke 0.6 ticks late
        node.realtime_tick(now)
    # rounding the 2.6-tick gap would have integrated two missed ticks, and the plant would
    # run a tick ahead of the clock from then on
    assert node.ticks_caught_up == 1 and node.ticks == 5
    node.realtime_tick(4.9 * DT)  # early for tick 5 (its grid instant): it re-anchors
    node.realtime_tick(6.9 * DT)
    assert node.ticks_caught_up == 2 and node.ticks == 8


def test_a_stall_longer_than_the_watchdog_takes_the_valve_to_zero_within_it(
        channel: str) -> None:
    node = make_node(channel, kind="full", seed=3, valve_watchdog_s=0.05)
    ctrl = Ctrl(channel)
    ctrl.send(3.0)
    node.realtime_tick(0.0)
    node.realtime_tick(0.2)  # a 200 ms stall, no command in it
    assert node.watchdog_trips == 1 and node.command == 0.0 and node.ticks == 201
    # 3 V acted for the first 50 ms of the stall only, then 0 V
    want = offline_feedback([3.0] * 50 + [0.0] * 151, "full", seed=3)[200][0]
    held = offline_feedback([3.0] * 201, "full", seed=3)[200][0]
    assert abs(node.feedback[0] - want) <= POS_TOL < abs(node.feedback[0] - held)


def test_realtime_run_returns_on_ctrl_c(channel: str) -> None:
    vc = VirtualClock()

    def sleep(s: float) -> None:
        vc.sleep(s)
        if vc.t > 0.01:
            raise KeyboardInterrupt

    node = make_node(channel, clock=vc, sleep=sleep, spin_s=0.0)
    assert node.run() == "interrupted"
    node.stop()
    assert node.run() == "stopped"


def test_set_param_reaches_the_plant_and_raises_the_fault_flag(channel: str) -> None:
    node = make_node(channel, "realtime", kind="full")
    ctrl = Ctrl(channel)
    beta = node.plant.params.beta
    node.set_param("beta", 0.5 * beta)
    assert node.plant.params.beta == 0.5 * beta and node.changed_params == {"beta": 0.5 * beta}
    node.realtime_tick(0.0)
    flags = named(ctrl.frames(), "SIM_STATUS")[0].signals
    assert flags["fault_beta"] == 1 and flags["fault_friction"] == 0
    node.set_param("beta", beta)  # back to the initial value: the flag clears
    assert node.changed_params == {}
    with pytest.raises(ParamError):
        node.set_param("no_such_param", 1.0)


@pytest.mark.parametrize(
    ("name", "flag"),
    [("beta", "fault_beta"), ("b", "fault_friction"), ("friction.coulomb", "fault_friction"),
     ("block.scale", "fault_block"), ("ps_nominal", "fault_supply"),
     ("supply_line.relief_pressure", "fault_supply"), ("valve.damping", "fault_valve"),
     ("sensors.position_noise_std", "fault_pos_sensor"),
     ("sensors.pressure_noise_std", "fault_pres_sensor"), ("mass", None), ("beta2", None)],
)
def test_fault_flag_of_a_parameter(name: str, flag: str | None) -> None:
    assert fault_flag(name) == flag


def test_out_of_range_feedback_is_clamped_with_its_status(channel: str) -> None:
    node = make_node(channel)
    ctrl = Ctrl(channel)
    node._send_tick((0.5, 600e5, 1e5, 70e5, 1e5))  # beyond the DBC's +-0.2 m and 500 bar
    frames = ctrl.frames()
    pos, pres = named(frames, "POS_FB")[0].signals, named(frames, "PRES_FB")[0].signals
    assert pos["pos_status"] == SensorStatus.OUT_OF_RANGE and pos["position"] == pytest.approx(0.2)
    assert pres["pres_status"] == SensorStatus.OUT_OF_RANGE and pres["p1"] == pytest.approx(500e5)


def test_status_line_and_stats_are_numbers(channel: str) -> None:
    vc = VirtualClock()
    node = make_node(channel, clock=vc, sleep=vc.sleep, spin_s=0.0)
    node.run(max_ticks=100)
    line = node.status_line()
    assert "\n" not in line and "mm" in line and "bar" in line and "Hz" in line
    stats = node.stats()
    assert all(isinstance(v, int | float) for v in stats.values())
    assert stats["ticks"] == 100 and stats["tx_rate_hz"] > 0.0


@pytest.mark.parametrize(
    "kw",
    [{"mode": "fast"}, {"dt": 0.0}, {"sensor_delay_s": -1e-3}, {"valve_watchdog_s": 0.0},
     {"resend_s": -1.0}],
)
def test_bad_arguments_raise(channel: str, kw: dict) -> None:
    with pytest.raises(ValueError):
        SimNode(open_virtual(channel), make_plant("control"), Codec.load(), **kw)
