"""The operator-mode loop against the simulator in one process and virtual time (the
operator and live-parameter tests' shared run)."""

from __future__ import annotations

import uuid
from collections.abc import Callable

import can

from bench.cli.run import with_arm_mode
from bench.config import load_config
from bench.logfile import read_csv
from bench.loop import ControllerNode, LoopOptions
from canbus.clock import VirtualClock
from dbc.codec import Codec
from sim_bus.faults import FaultInjector
from sim_bus.node import SimNode
from sim_bus.plant import make_plant
from tests.support.vclock import virtual_wall_clock


def run_operator_loop(tmp_path, monkeypatch, duration: float,
                      script: dict[int, Callable[[str], None]],
                      faults: tuple[str, ...] = ()) -> dict:
    """The loop in operator mode against the simulator; ``script[k](channel)`` runs at the
    start of controller tick k, before the loop drains the bus (so tick k sees its frames)."""
    channel = f"test-op-{uuid.uuid4().hex[:8]}"
    cfg = with_arm_mode(load_config(), "operator")
    buses = [can.Bus(interface="virtual", channel=channel, ignore_config=True) for _ in range(3)]
    sim_bus, ctl_bus, mon = buses
    vc = VirtualClock()
    virtual_wall_clock(monkeypatch, vc)
    sim = SimNode(sim_bus, make_plant("control", cfg.plant, seed=0),
                  Codec.load(secoc_key=cfg.secoc.key_bytes),  # as rac sim: it signs the feedback
                  mode="realtime", clock=vc, sleep=vc.sleep, spin_s=0.0,
                  faults=FaultInjector(list(faults), seed=0))
    opts = LoopOptions(duration_s=duration, controller="rac", gain_set="control",
                       sync_to_feedback=False, spin_s=0.0)
    events: list[str] = []
    node: ControllerNode

    def peer(now: float) -> None:
        sim.realtime_tick(now)
        k = node.result.ticks
        if k in script and not node.closing:
            script.pop(k)(channel)

    node = ControllerNode(ctl_bus, cfg, opts, tmp_path / "run", clock=vc, sleep=vc.sleep,
                          wall=vc,
                          peer=peer, event=events.append)
    try:
        result = node.run()
        rx = Codec.load().receiver()
        frames = [rx.decode(m) for m in iter(lambda: mon.recv(0.0), None)]
    finally:
        for b in buses:
            b.shutdown()
    assert not script, f"script steps not run: {sorted(script)}"
    return {"node": node, "result": result, "events": events, "offset": sim.k - result.ticks,
            "frames": frames, "cmds": [r for r in frames if r.name == "VALVE_CMD"],
            "status": [r for r in frames if r.name == "CTRL_STATUS"],
            "log": read_csv(tmp_path / "run" / "log.csv")}
