"""Two controllers on one valve (issue 12, item 9): both see the other and stop, within a few
ticks, with FAULT SECOND_CONTROLLER.

One process, one virtual clock, the `virtual` bus (deterministic, as
tests/integration/test_faults_supervisor.py): the simulator and a second controller B run as
controller A's peer; from tick ``B_START`` of A, B drains and ticks once per A tick with the
loop's own per-tick code (``ControllerNode._drain``, ``_tick``). Before, ``drain`` dropped every
VALVE_CMD, SECOC_SYNC and CTRL_STATUS as an own echo: A never noticed B, and B sat RUNNING with
each of its commands rejected by the valve.
"""

from __future__ import annotations

import dataclasses

import pytest

from bench.config import load_config
from dbc.enums import ControllerState, FaultCode
from tests.support.virtual_bench import run_options, virtual_bench

B_START = 150  # A's tick at which B starts
BOUND = 3  # ticks from B's first frames to each one's FAULT


@pytest.mark.parametrize("secoc", [True, False], ids=["secoc", "no-secoc"])
@pytest.mark.parametrize("echo", [False, True], ids=["socketcan-like", "echoing"])
def test_both_controllers_see_the_other_and_stop(tmp_path, monkeypatch, secoc, echo) -> None:
    cfg = load_config()
    if not secoc:
        cfg = dataclasses.replace(cfg, secoc=dataclasses.replace(cfg.secoc, enabled=False))
    with virtual_bench(monkeypatch, cfg, tag="test-two") as vb:
        sim = vb.sim
        opts = run_options(0.3)
        b = vb.controller(cfg, opts, tmp_path / "b", bus=vb.bus(receive_own_messages=echo),
                          peer=None)
        b_ticks: list[int] = []

        def peer(now: float) -> None:
            sim.realtime_tick(now)
            if a.k + 1 >= B_START and a.result.ticks >= B_START:
                b._drain()
                b._tick(len(b_ticks), 0.0)
                b_ticks.append(a.k + 1)  # the A tick this B tick ran before

        a = vb.controller(cfg, opts, tmp_path / "a", bus=vb.bus(receive_own_messages=echo),
                          peer=peer)
        try:
            a.run()
        finally:
            b.writer.close()
    assert b_ticks, "B never ran"
    for node, start in ((a, b_ticks[0]), (b, 0)):
        sup = node.sup
        assert sup.state is ControllerState.FAULT, sup.message
        assert sup.fault is FaultCode.SECOND_CONTROLLER, sup.message
        trip = next(tr for tr in sup.transitions if tr.to is ControllerState.FAULT)
        assert 0 <= trip.tick - start <= BOUND, (trip, start)
        assert "another controller" in sup.message
    # A ran alone until B came: no false alarm on its own echoes before
    a_trip = next(tr for tr in a.sup.transitions if tr.to is ControllerState.FAULT)
    assert a_trip.tick >= B_START
    assert a.result.rx_bad.get("SECOND_CONTROLLER", 0) >= 1


def test_a_controller_alone_on_an_echoing_bus_never_takes_its_echoes_for_another(
        tmp_path, monkeypatch) -> None:
    cfg = load_config()
    with virtual_bench(monkeypatch, cfg, tag="test-one") as vb:
        a = vb.controller(cfg, run_options(0.3), tmp_path / "a",
                          bus=vb.bus(receive_own_messages=True))
        a.run()
    assert a.sup.fault is FaultCode.NONE, a.sup.message
    assert not a.result.rx_bad, a.result.rx_bad
