"""Each injected fault against the supervisor, end to end but in one process and virtual time.

The simulator node (with its FaultInjector) runs as the controller loop's peer on one virtual
clock, over the python-can `virtual` bus: deterministic. For each fault: the controller ends in
the documented state (docs/safety.md) within the stated bound, every command after that is the
safe one with enable off, the loop stays up to its end, and the log holds every tick. The
frames' receive stamps and the loop's wall clock read the virtual clock too (``vclock``).
"""

from __future__ import annotations

import dataclasses
import itertools

import can
import numpy as np
import pytest

from bench.config import BenchConfig, load_config
from bench.logfile import read_csv
from dbc.codec import Codec
from dbc.enums import ControllerState, FaultCode, Status
from tests.support.virtual_bench import received, run_options, virtual_bench

S, F = ControllerState, FaultCode
AT = 0.2  # [s] when the fault starts
DURATION = 0.5

CASES = [
    # fault spec, expected state, expected code, bound [ticks] after AT
    ("corrupt:frame=POS_FB", S.FAULT, F.E2E_ERROR, 5),
    ("truncate:frame=PRES_FB", S.FAULT, F.E2E_ERROR, 5),
    ("duplicate:frame=POS_FB", S.FAULT, F.E2E_ERROR, 5),
    ("stop", S.SAFE, F.RX_TIMEOUT, 11),
    ("drop:p=1.0,frame=POS_FB", S.SAFE, F.RX_TIMEOUT, 11),
    ("spike:sensor=position,offset=0.16", S.FAULT, F.POSITION_LIMIT, 2),  # inside the DBC range
    ("spike:sensor=position,offset=0.3", S.FAULT, F.SENSOR_FAULT, 2),  # beyond: OUT_OF_RANGE
    ("spike:sensor=pressure,offset=3e7", S.FAULT, F.PRESSURE_LIMIT, 2),
    # bit-identical position under a mean command >= 1 V: freeze_ticks + freeze_lag_ticks = 13
    # samples at the least; the RAC's command passes 1 V a few ticks after the freeze
    ("freeze:sensor=position", S.FAULT, F.SENSOR_FAULT, 26),
    ("supply", S.FAULT, F.SUPPLY_LOW, 20),  # ps 14 bar: supply_ticks samples below 35 bar
    # ticks without a complete new sample (40 % of them here): rx_miss_burst = 50 within
    # rx_miss_window_ticks = 200
    ("delay:ticks=2,jitter=2", S.FAULT, F.RX_JITTER, 200),
]


def _run(tmp_path, monkeypatch, spec: str | None, cfg: BenchConfig | None = None,
         duration: float = DURATION, plant: str = "control", gain_set: str = "control",
         controller: str = "rac", trace=None, secoc: bool = False):
    cfg = cfg or load_config()
    if not secoc:  # a simulator without the key cannot sign its feedback
        cfg = dataclasses.replace(cfg, secoc=dataclasses.replace(cfg.secoc, feedback=False))
    specs = [f"{spec}{',' if ':' in spec else ':'}at={AT}"] if spec else []
    with virtual_bench(monkeypatch, cfg, plant=plant, tag="test-fs", sign=secoc,
                       faults=specs) as vb:
        sim = vb.sim
        mon = vb.bus()
        opts = run_options(duration, controller, gain_set)
        node = vb.controller(cfg, opts, tmp_path / "run", trace=trace)
        result = node.run()
        cmds = [r for r in received(mon) if r.name == "VALVE_CMD"]
    # the simulator ticked alone while the controller waited for its first feedback
    offset = sim.k - result.ticks
    node.sim = sim  # type: ignore[attr-defined]  # for the SecOC tests' counters
    return node, result, cmds, read_csv(tmp_path / "run" / "log.csv"), offset


@pytest.mark.parametrize(("spec", "state", "code", "bound"), CASES,
                         ids=[c[0].split(":")[0] + ":" + c[0].split(",")[0].split("=")[-1]
                              for c in CASES])
def test_fault_reaches_the_documented_state_within_its_bound(tmp_path, monkeypatch, spec,
                                                             state, code, bound) -> None:
    node, result, cmds, log, offset = _run(tmp_path, monkeypatch, spec)
    sup = node.sup
    assert sup.state is state and sup.fault is code, sup.message
    trip = next(tr for tr in sup.transitions if tr.to is state)
    t_fault = round(AT / node.dt) - offset  # the fault's first tick, in controller ticks
    assert 0 <= trip.tick - t_fault <= bound, (trip, t_fault)
    n = round(DURATION / node.dt)
    assert result.ticks == n == len(log)  # the loop stayed up and logged every tick
    assert set(log["u"][trip.tick:]) == {0.0}
    assert np.all(log["state"][trip.tick:] == float(state))
    after = [r for r in cmds if r.ok][-(n - trip.tick):]
    assert after and all(r.signals["enable"] == 0 and r.signals["command"] == 0.0
                         for r in after)


@pytest.mark.parametrize("spec", ["unknown:id=0x7F0", "flood:n=4", "beta:fraction=0.7"])
def test_faults_the_loop_rides_through(tmp_path, monkeypatch, spec) -> None:
    """Frames on IDs the DBC does not define are ignored, and less stiff oil is within what
    the loop tolerates: no fault, and it tracks on (within 100 um)."""
    node, result, _cmds, log, _ = _run(tmp_path, monkeypatch, spec)
    assert node.sup.fault is F.NONE, node.sup.message
    assert not any(tr.to is S.FAULT for tr in node.sup.transitions)
    assert result.ticks == len(log) == round(DURATION / node.dt)
    e = log["y"] - log["y_d"]
    assert np.max(np.abs(e[len(e) // 2:])) < 100e-6


@pytest.mark.parametrize("spec", [
    # Feedback held 2 ticks: the frames carry no sample time, so the delay predictor cannot
    # see it, and the RAC, which cancels the hydraulic stiffness, tracks to about a millimetre
    # (a frame-age check would need a sample timestamp in the frames).
    "delay:ticks=2",
    # Pressures held (a live counter, constant values): a steady flow gives steady pressures,
    # so nothing tells a frozen pressure sensor from a healthy one but its noise, which a
    # sensor need not have; the RAC, whose law uses the pressures, tracks worse.
    "freeze:sensor=pressure",
])
def test_undetectable_faults_degrade_tracking_without_a_fault(tmp_path, monkeypatch,
                                                              spec) -> None:
    """Below the supervisor's 10 mm tracking limit: no fault, the loop runs on (findings,
    noted in docs/safety.md)."""
    node, result, _cmds, log, _ = _run(tmp_path, monkeypatch, spec)
    assert node.sup.fault is F.NONE, node.sup.message
    assert result.ticks == len(log) == round(DURATION / node.dt)
    e = log["y"] - log["y_d"]
    assert 100e-6 < np.max(np.abs(e[len(e) // 2:])) < node.sup.cfg.tracking_limit


def test_a_moderate_frame_loss_stays_below_the_jitter_bound(tmp_path, monkeypatch) -> None:
    """5 % of the feedback frames dropped: about a tenth of the ticks lack a new sample, below
    the 25 % of rx_miss_burst / rx_miss_window_ticks; the loop rides through."""
    node, result, _cmds, _log, _ = _run(tmp_path, monkeypatch, "drop:p=0.05")
    assert node.sup.fault is F.NONE, node.sup.message
    after = result.ticks - round(AT / node.dt)
    assert 0.05 * after < result.stale_ticks < 0.2 * after


def _standstill(cfg: BenchConfig) -> BenchConfig:
    ref = dataclasses.replace(cfg.reference, params={"paper-sine": {"amplitude": 0.0}})
    return dataclasses.replace(cfg, reference=ref)


@pytest.mark.parametrize(("plant", "gain_set", "controller"), [
    ("control", "control", "rac"), ("full", "bench", "rac"),
    pytest.param("full", "bench", "pid", marks=pytest.mark.slow)])  # the RAC's two: fast
def test_a_healthy_bench_at_standstill_never_trips_the_freeze_check(
        tmp_path, monkeypatch, plant, gain_set, controller) -> None:
    """Holding still with sensor noise: the 1 um position sensor reads bit-identical samples
    for as long as the check's window or longer, but the command stays well below 1 V."""
    frames: list[can.Message] = []
    cfg = _standstill(load_config())
    node, result, _cmds, log, _ = _run(tmp_path, monkeypatch, None, cfg=cfg, duration=2.0,
                                       plant=plant, gain_set=gain_set, controller=controller,
                                       trace=frames.append)
    assert [tr.to for tr in node.sup.transitions] == [S.READY, S.ARMED, S.RUNNING, S.STOPPING,
                                                      S.SAFE]
    assert node.sup.fault is F.NONE and result.ticks == len(log) == 2000
    rx = Codec.load().receiver()
    y = [r.signals["position"] for r in map(rx.decode, frames) if r.ok and r.name == "POS_FB"]
    longest = run = 0
    for a, b in itertools.pairwise(y):
        run = run + 1 if a == b else 0
        longest = max(longest, run)
    c = node.sup.cfg
    assert longest >= c.freeze_ticks + c.freeze_lag_ticks  # the window was filled
    assert np.max(np.abs(log["u"])) < 0.5 * c.freeze_u_min


@pytest.mark.parametrize("spec", ["rogue:u=-9.5,ahead=1",  # ahead=2: the same check, slow
                                  pytest.param("rogue:u=9.5,ahead=2", marks=pytest.mark.slow),
                                  "replay:lag=15"])
def test_with_secoc_a_rogue_just_ahead_does_not_move_the_valve(tmp_path, monkeypatch,
                                                                spec) -> None:
    """SecOC on both sides (the default config's key): a second VALVE_CMD stream aligned 1-2
    counts ahead of the controller's, or its own frames replayed one count ahead, took the
    valve over with counters alone; now every one of its frames fails the MAC, and the run is
    the run without it, tick for tick."""
    ref_node, _, _, ref, _ = _run(tmp_path / "ref", monkeypatch, None, secoc=True)
    node, result, _cmds, log, _ = _run(tmp_path / "rogue", monkeypatch, spec, secoc=True)
    sim = node.sim  # type: ignore[attr-defined]
    assert node.sup.fault is F.NONE, node.sup.message
    assert result.ticks == len(log) == round(DURATION / node.dt)
    assert sim.faults.rogue_sent > 250
    assert set(sim.commands_rejected) == {Status.AUTH_ERROR}  # the last one may be queued
    assert sim.faults.rogue_sent - 1 <= sim.commands_rejected_total <= sim.faults.rogue_sent
    assert sim.syncs_adopted == 1 and sim.watchdog_trips == 0
    for col in ("y", "u", "p1", "p2"):
        assert np.array_equal(log[col], ref[col]), col
    e = log["y"] - log["y_d"]
    assert np.max(np.abs(e[len(e) // 2:])) < 100e-6
    assert ref_node.sup.fault is F.NONE
