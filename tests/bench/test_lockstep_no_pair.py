"""Lockstep with corrupted feedback (found by benchmarks/fault_soak.py): frames keep coming but
no valid POS_FB and PRES_FB pair, so the controller cannot answer and the simulator never
steps. It hung for ever; now the run ends after ``lockstep_timeout_s`` (FAULT E2E_ERROR latched
by the bad frames first), every tick it ran logged."""

from __future__ import annotations

import threading
import time
import uuid

from bench.config import load_config
from bench.logfile import read_csv
from bench.loop import ControllerNode, LoopOptions
from dbc.codec import Codec
from dbc.enums import ControllerState, FaultCode
from sim_bus.faults import FaultInjector
from sim_bus.node import SimNode
from sim_bus.plant import make_plant
from tests.support.vbus import open_virtual


def test_lockstep_with_every_pos_fb_corrupted_ends_instead_of_hanging(tmp_path) -> None:
    cfg = load_config()
    channel = f"test-nopair-{uuid.uuid4().hex[:8]}"
    sim = SimNode(open_virtual(channel), make_plant("control", cfg.plant, seed=0),
                  Codec.load(secoc_key=cfg.secoc.key_bytes), mode="lockstep", dt=cfg.loop.dt,
                  resend_s=0.02, faults=FaultInjector(["corrupt:frame=POS_FB,at=0.1"], seed=0))
    thread = threading.Thread(target=sim.run, daemon=True)
    thread.start()
    opts = LoopOptions(mode="lockstep", duration_s=0.5, gain_set="control",
                       lockstep_timeout_s=0.5)
    node = ControllerNode(open_virtual(channel), cfg, opts, tmp_path / "run",
                          event=lambda line: None)
    t0 = time.monotonic()
    try:
        result = node.run()
    finally:
        sim.stop()
        thread.join(10.0)
    assert time.monotonic() - t0 < 30.0  # ended by itself (a hang guard, not a timing goal)
    assert node.sup.state is ControllerState.FAULT and node.sup.fault is FaultCode.E2E_ERROR
    assert 99 <= result.ticks <= 101  # the run ended at the fault, not after 500 ticks
    assert len(read_csv(tmp_path / "run" / "log.csv")) == result.ticks
