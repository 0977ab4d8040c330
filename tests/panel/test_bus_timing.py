"""The panel's bus view of the loop's timing and transitions (CTRL_TIMING_*, CTRL_TRANSITION),
and ``rac panel --log`` reading a run's CAN trace and its estimates' bounds (docs/panel.md)."""

from __future__ import annotations

import json
import math
import shutil
import time

import can
import numpy as np
import pytest

from bench.config import load_config
from bench.panel.feed import INDEX, window_summary
from bench.panel.hub import TIMING_EDGES, Hub
from bench.panel.sources import BusFrames, estimate_bounds, load_run
from bench.trace import CanTrace
from dbc.codec import Codec
from dbc.enums import ControllerState, FaultCode
from tests.support.virtual_bench import run_options, virtual_bench

S = ControllerState


def test_window_summary_spreads_each_window_between_its_quantiles() -> None:
    w = np.array([[100, 10e-6, 100e-6, 400e-6, 1.5e-3]] * 10 + [[0, 0, 0, 0, 0]])
    out = window_summary(w, TIMING_EDGES)
    assert out["n"] == 1000 and sum(out["hist"]) == pytest.approx(1000, abs=2)
    assert out["p50"] == pytest.approx(100e-6) and out["p99"] == pytest.approx(400e-6)
    assert out["max"] == 1.5e-3
    hist = np.array(out["hist"])
    assert hist[:2].sum() == pytest.approx(500, abs=2)  # half in [10, 100] us: bins 0, 1
    assert hist[2:8].sum() == pytest.approx(490, abs=2)  # 49 % in [100, 400] us
    assert (hist[8:30] > 0).all() and hist[30:].sum() == 0  # the last 1 % up to 1.5 ms
    zero = window_summary(np.array([[100, 0, 0, 0, 0]] * 3), TIMING_EDGES)  # virtual time
    assert zero["hist"][0] == 300 and zero["p99"] == 0.0 and zero["max"] == 0.0
    none = window_summary(np.zeros((0, 5)), TIMING_EDGES)
    assert none["n"] == 0 and math.isnan(none["p50"]) and sum(none["hist"]) == 0


def test_bus_frames_feed_the_timing_windows_and_the_transitions_with_their_ticks() -> None:
    codec = Codec.load()
    hub = Hub("bus")
    frames = BusFrames(hub, [], dt=1e-3)

    def send(name: str, signals: dict) -> None:
        msg = codec.encode(name, signals, saturate=True)
        msg.timestamp = now = time.monotonic()  # as the live source stamps a window
        frames.frame(msg, now)

    send("CTRL_STATUS", {"state": 3, "fault_code": 0, "overrun_count": 2, "rx_error_count": 0})
    for i in range(5):
        send("CTRL_TIMING_LATE", {"late_n": 100, "late_min": 0.0, "late_p50": 20e-6,
                                  "late_p99": 300e-6, "late_max": 900e-6 + i * 10e-6})
        send("CTRL_TIMING_COMPUTE", {"compute_n": 100, "compute_min": 80e-6,
                                     "compute_p50": 120e-6, "compute_p99": 400e-6,
                                     "compute_max": 600e-6})
    tr = {"tr_count": 5, "tr_tick": 12_345, "tr_from": int(S.RUNNING), "tr_to": int(S.FAULT),
          "tr_fault": int(FaultCode.OVERRUN)}
    send("CTRL_TRANSITION", tr)
    send("CTRL_TRANSITION", tr)  # the 100 ms repeat
    send("CTRL_STATUS", {"state": 6, "fault_code": 3, "overrun_count": 100, "rx_error_count": 0})
    assert hub.transitions == ["tick 12345 t 12.345 s: RUNNING -> FAULT [OVERRUN]"]
    assert hub.state == "FAULT" and hub.counters["overruns"] == 100
    timing = hub.status()["timing"]
    late, comp, age = timing["tick_late_s"], timing["compute_s"], timing["fb_age_s"]
    assert late["n"] == 500 and late["windows"] == 5
    assert sum(late["hist"]) == pytest.approx(500, abs=0.5)
    assert late["p50"] == pytest.approx(20e-6, abs=1e-6)
    assert late["p99"] == pytest.approx(300e-6, abs=1e-6)
    assert late["max"] == pytest.approx(940e-6, abs=1e-6)
    assert comp["p50"] == pytest.approx(120e-6, abs=1e-6) and comp["max"] == pytest.approx(600e-6)
    assert age["n"] == 0  # no window of it: the rows' (nan) statistics


@pytest.fixture(scope="module")
def traced_run(tmp_path_factory):
    """A 0.6 s RAC run in virtual time with its CAN trace (.blf) and meta.json, as `rac run
    --trace` leaves them."""
    from bench.cli.run import write_meta

    d = tmp_path_factory.mktemp("traced") / "run"
    cfg = load_config()
    with pytest.MonkeyPatch.context() as mp, virtual_bench(mp, cfg, tag="test-trace") as vb:
        opts = run_options(0.6)
        d.mkdir(parents=True)
        trace = CanTrace(d / "trace.blf")
        node = vb.controller(cfg, opts, d, trace=trace.record)
        node.run()
        trace.close()
    assert write_meta(d, cfg, opts, node, extra={"trace": str(d / "trace.blf")})
    return d, node


def test_a_run_with_a_trace_shows_its_log_estimates_in_bounds_and_its_frames(traced_run):
    d, node = traced_run
    meta = json.loads((d / "meta.json").read_text())
    assert set(meta["extra"]["estimate_bounds"]) == {"th1", "th2", "th3"}
    hub = Hub("log", live=False)
    load_run(d, hub)
    assert hub.feed.count == node.result.ticks  # the log's rows: every tick
    assert hub.est_labels == ["theta1_hat", "theta2_hat", "theta3_hat"]
    rows = hub.feed.window(math.inf, 10**9)
    est = rows[:, [INDEX["est1"], INDEX["est2"], INDEX["est3"]]]
    assert np.isfinite(est[-1]).all() and ((est[-1] > 0) & (est[-1] < 1)).all()
    assert hub.rates["POS_FB"] == pytest.approx(1000, rel=0.05)  # frames per second of run
    assert hub.rates["CTRL_TIMING_LATE"] == pytest.approx(10, rel=0.3)
    assert 0.2 < hub.bus_load < 0.6 and hub.counters["trace"] == "trace.blf"
    assert len(hub.windows["tick_late_s"]) == 6  # the controller's timing windows, but ...
    late = hub.status()["timing"]["tick_late_s"]
    assert "windows" not in late and late["n"] == node.result.ticks  # ... the log's every tick
    ticks = [tr.tick for tr in node.sup.transitions]
    assert [int(line.split()[1]) for line in hub.transitions] == ticks  # meta.json's, ticks
    assert hub.state == "SAFE"


def test_a_trace_alone_gives_the_plots_the_timing_and_the_transitions(traced_run, tmp_path):
    d, node = traced_run
    only = tmp_path / "only"
    only.mkdir()
    shutil.copy(d / "trace.blf", only / "trace.blf")
    for target in (only, only / "trace.blf"):  # a directory holding a trace, or the file
        hub = Hub("log", live=False)
        load_run(target, hub)
        rx = Codec.load().receiver()  # one row per valid POS_FB, as the panel decodes them
        with can.LogReader(str(d / "trace.blf")) as reader:
            n_pos = sum(r.ok and r.name == "POS_FB" for r in map(rx.decode, reader))
        assert hub.feed.count == n_pos >= node.result.ticks  # and those before the first tick
        assert hub.counters["trace_frames"] > n_pos
        rows = hub.feed.window(math.inf, 10**9)
        assert np.isfinite(rows[-100:, [INDEX["y"], INDEX["p1"], INDEX["u"]]]).all()
        assert [int(line.split()[1]) for line in hub.transitions] == [
            tr.tick for tr in node.sup.transitions]
        assert hub.state == "SAFE"
        timing = hub.status()["timing"]["tick_late_s"]
        assert timing["windows"] == 6 and timing["n"] >= 500  # the run's 0.6 s


def test_estimate_bounds_from_the_config_when_meta_has_none() -> None:
    cfg = load_config()
    arc = estimate_bounds({"extra": {"controller": "arc", "gains": "full"}}, cfg)
    assert set(arc) == {"eta_h", "block_h", "fc_h", "d_h", "lag_h"}
    assert all(lo < hi for lo, hi in arc.values())
    assert estimate_bounds({"extra": {"controller": "pid", "gains": "full"}}, cfg) == {}
    assert estimate_bounds({}, cfg) == {}
