"""Lockstep from a controller that starts late: a backlog of the simulator's re-sends.

The simulator re-sends its first tick until it is answered; a controller that opens the bus
and then takes its time (imports in an emulated VM, a loaded machine) finds dozens of re-sends
queued. With a 4-bit alive counter, answering each of them would give some answers the counter
of a later tick's POS_FB. The run must still equal the offline run sample for sample. Both
nodes run in this process over python-can's `virtual` bus, the simulator in a thread.
"""

from __future__ import annotations

import threading
import time
import uuid

import numpy as np
import pytest

from bench.config import load_config
from bench.logfile import read_csv
from bench.loop import ControllerNode, LoopOptions
from bench.offline import RunSpec, run_offline
from dbc.codec import Codec
from sim_bus.node import SimNode
from sim_bus.plant import make_plant
from tests.support.vbus import open_virtual

DURATION = 0.3


@pytest.mark.parametrize("backlog", [16, 40])
def test_lockstep_after_a_backlog_of_resends_equals_the_offline_run(tmp_path, backlog) -> None:
    cfg = load_config()
    channel = f"test-backlog-{uuid.uuid4().hex[:8]}"
    ctl_bus = open_virtual(channel)  # open first: the re-sends queue here, unread
    sim = SimNode(open_virtual(channel), make_plant("control", cfg.plant, seed=0),
                  Codec.load(secoc_key=cfg.secoc.key_bytes), mode="lockstep", dt=cfg.loop.dt,
                  resend_s=0.002)
    thread = threading.Thread(target=sim.run, kwargs={"max_ticks": round(DURATION * 1e3) + 1},
                              daemon=True)
    thread.start()
    try:
        deadline = time.monotonic() + 30.0
        while sim.resends < backlog and time.monotonic() < deadline:
            time.sleep(0.001)
        assert sim.resends >= backlog
        sim.resend_s = 0.05  # from here on a re-send only where the controller is slow
        opts = LoopOptions(mode="lockstep", duration_s=DURATION, controller="rac",
                           gain_set="control")
        node = ControllerNode(ctl_bus, cfg, opts, tmp_path / "run")
        result = node.run()
    finally:
        sim.stop()
        thread.join(10.0)
    assert result.reason == "completed" and result.ticks == round(DURATION * 1e3)
    log = read_csv(tmp_path / "run" / "log.csv")
    off = run_offline(cfg, RunSpec(plant="control", duration=DURATION,
                                   bus_frames=True)).log.to_log()
    for col in ("y", "u", "theta1_hat"):
        scale = np.max(np.abs(off[col]))
        assert np.max(np.abs(log[col] - off[col])) <= 1e-8 * scale, col
