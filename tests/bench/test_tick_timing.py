"""The loop's timing and transitions on the bus: CTRL_TIMING_* and CTRL_TRANSITION through the
DBC, the windows' statistics, and a virtual-time run sending them (docs/panel.md)."""

from __future__ import annotations

import math

import can
import pytest

from bench.config import load_config
from bench.slow_frames import SlowFrames
from bench.supervisor import Transition
from bench.tick_timing import FRAMES, OFFSET, TickTiming, window_stats
from dbc.codec import Codec
from dbc.enums import ControllerState, FaultCode
from tests.support.virtual_bench import received, run_options, virtual_bench

S = ControllerState


@pytest.fixture(scope="module")
def codec() -> Codec:
    return Codec.load()


def test_window_stats_are_nearest_rank_of_the_finite_values() -> None:
    values = [float(i) for i in range(100, 0, -1)] + [math.nan, math.inf]
    assert window_stats(values) == (100, 1.0, 50.0, 99.0, 100.0)
    assert window_stats([3.0]) == (1, 3.0, 3.0, 3.0, 3.0)
    assert window_stats([math.nan] * 5) == (0, 0.0, 0.0, 0.0, 0.0)
    assert window_stats([]) == (0, 0.0, 0.0, 0.0, 0.0)


def _decode(codec: Codec, msgs: list[can.Message]) -> dict[str, dict]:
    rx = codec.receiver()
    out = {}
    for m in msgs:
        r = rx.decode(m)
        assert r.ok, r.status
        out[r.name] = r.signals
    return out


def test_timing_frames_carry_the_window_through_the_dbc(codec: Codec) -> None:
    tt = TickTiming(codec, 1e-3)
    sent: dict[int, can.Message] = {}
    for k in range(1, 106):
        msg = tt.frame(k)
        if msg is not None:
            sent[k] = msg
        i = (k - OFFSET) % 100  # the window closed at tick 5 holds ticks 5..104
        tt.sample(i * 10e-6, 100e-6 + i * 1e-6, math.nan if k % 2 else 300e-6)
    # the first window (ticks 1..4) at tick 5, 6, 7; the second at 105, 106, 107
    assert sorted(sent) == [5, 6, 7, 105]
    assert [sent[k].arbitration_id for k in (5, 6, 7)] == [
        codec.frame(name).frame_id for name, _ in FRAMES]
    for k in (106, 107):
        sent[k] = tt.frame(k)
    assert tt.frame(108) is None
    s = _decode(codec, [sent[k] for k in (105, 106, 107)])
    late, comp, age = (s[name] for name, _ in FRAMES)
    assert late["late_n"] == 100
    assert late["late_min"] == 0.0
    assert late["late_p50"] == pytest.approx(490e-6, abs=1e-6)
    assert late["late_p99"] == pytest.approx(980e-6, abs=1e-6)
    assert late["late_max"] == pytest.approx(990e-6, abs=1e-6)
    assert comp["compute_n"] == 100
    assert comp["compute_min"] == pytest.approx(100e-6, abs=1e-6)
    assert comp["compute_p50"] == pytest.approx(149e-6, abs=1e-6)
    assert comp["compute_max"] == pytest.approx(199e-6, abs=1e-6)
    assert age["fbage_n"] == 50  # the nan ones are not counted
    assert age["fbage_p99"] == pytest.approx(300e-6, abs=1e-6)


def test_timing_frames_saturate_and_say_when_there_is_no_value(codec: Codec) -> None:
    tt = TickTiming(codec, 1e-3)
    for _ in range(300):  # more than a window: the window keeps its first 100
        tt.sample(5e-3, 20e-3, math.nan)
    msgs = [tt.frame(k) for k in (OFFSET, OFFSET + 1, OFFSET + 2)]
    s = _decode(codec, msgs)
    late, comp, age = (s[name] for name, _ in FRAMES)
    assert late["late_n"] == 100 and late["late_p50"] == pytest.approx(1.023e-3)
    assert late["late_p99"] == pytest.approx(2.047e-3)
    assert comp["compute_max"] == pytest.approx(16.383e-3)
    assert age == {**age, "fbage_n": 0, "fbage_min": 0.0, "fbage_p50": 0.0, "fbage_max": 0.0}
    empty = _decode(codec, [tt.frame(k) for k in (100 + OFFSET, 101 + OFFSET, 102 + OFFSET)])
    assert [empty[name][f"{prefix}_n"] for name, prefix in FRAMES] == [0, 0, 0]


def test_a_sample_allocates_nothing_and_stores_three_floats(codec: Codec) -> None:
    tt = TickTiming(codec, 1e-3)
    bufs = (tt._late, tt._comp, tt._age)
    tt.sample(1.0, 2.0, 3.0)
    assert (tt._late, tt._comp, tt._age) == bufs and [b[0] for b in bufs] == [1.0, 2.0, 3.0]
    assert all(len(b) == 100 for b in bufs)


def test_transition_frames_one_each_and_the_last_repeated(codec: Codec) -> None:
    slow = SlowFrames(codec, 1e-3)
    trs = [Transition(3, 0.003, S.INIT, S.READY, FaultCode.NONE, ""),
           Transition(70_000, 70.0, S.RUNNING, S.FAULT, FaultCode.OVERRUN, "late")]
    rx = codec.receiver()
    new = [rx.decode(m).signals for m in slow.transitions(70_000, trs, 0)]
    assert [(s["tr_count"], s["tr_tick"], s["tr_from"], s["tr_to"], s["tr_fault"])
            for s in new] == [(1, 3, S.INIT, S.READY, 0), (2, 70_000, S.RUNNING, S.FAULT,
                                                           FaultCode.OVERRUN)]
    assert slow.transitions(70_001, trs, 2) == []  # nothing new, not on the cycle
    again = slow.transitions(70_008, trs, 2)  # on the cycle: the last again
    assert [rx.decode(m).signals["tr_tick"] for m in again] == [70_000]
    assert slow.transitions(70_008, [], 0) == []
    assert slow.transitions(None, trs, 2) == []


def test_a_virtual_time_run_sends_its_timing_and_each_transition_with_its_tick(
        tmp_path, monkeypatch) -> None:
    """The loop and the simulator in virtual time: every 100 ticks the three timing frames
    with the ticks run since; one CTRL_TRANSITION per supervisor transition, its tick the
    supervisor's, the final SAFE included."""
    cfg = load_config()
    with virtual_bench(monkeypatch, cfg, tag="test-tt") as vb:
        mon = vb.bus()
        node = vb.controller(cfg, run_options(0.6), tmp_path / "run")
        node.run()
        got: dict[str, list[dict]] = {}
        for r in received(mon):
            if r.ok and r.name.startswith(("CTRL_TIMING", "CTRL_TRANSITION")):
                got.setdefault(r.name, []).append(r.signals)
    n_late = [s["late_n"] for s in got["CTRL_TIMING_LATE"]]
    assert len(n_late) == 6 and n_late[1:] == [100] * 5  # 600 ticks: 6 windows
    assert sum(n_late) <= node.result.ticks
    assert [s["fbage_n"] for s in got["CTRL_TIMING_FB_AGE"]][1:] == [100] * 5
    assert len(got["CTRL_TIMING_COMPUTE"]) == 6
    seen = {(s["tr_count"], s["tr_tick"], s["tr_from"], s["tr_to"])
            for s in got["CTRL_TRANSITION"]}
    want = {((i + 1) % 16, tr.tick, int(tr.frm), int(tr.to))
            for i, tr in enumerate(node.sup.transitions)}
    assert seen == want and len(want) >= 4
    assert max(seen, key=lambda x: x[0])[3] == S.SAFE
