"""The identification's command dither on the bus loop: in lockstep, the loop adds it to the
controller's command as the offline run does (sample for sample), logs the command it sent,
and keeps it within the valve's range. Both nodes in this process over python-can's
`virtual` bus, the simulator in a thread."""

from __future__ import annotations

import math
import threading
import uuid

import numpy as np

from bench.config import load_config
from bench.dither import Dither
from bench.excite import Design
from bench.logfile import read_csv
from bench.loop import ControllerNode, LoopOptions
from bench.offline import RunSpec, run_offline
from dbc.codec import Codec
from sim_bus.node import SimNode
from sim_bus.plant import make_plant
from tests.support.vbus import open_virtual

DURATION = 0.3


def _lockstep(cfg, tmp_path, dither, name):
    channel = f"test-dither-{uuid.uuid4().hex[:8]}"
    ctl_bus = open_virtual(channel)
    sim = SimNode(open_virtual(channel), make_plant("control", cfg.plant, seed=0),
                  Codec.load(secoc_key=cfg.secoc.key_bytes), mode="lockstep", dt=cfg.loop.dt)
    thread = threading.Thread(target=sim.run, kwargs={"max_ticks": round(DURATION * 1e3) + 1},
                              daemon=True)
    thread.start()
    try:
        opts = LoopOptions(mode="lockstep", duration_s=DURATION, controller="rac",
                           gain_set="control", dither=dither)
        result = ControllerNode(ctl_bus, cfg, opts, tmp_path / name).run()
    finally:
        sim.stop()
        thread.join(10.0)
    assert result.reason == "completed" and result.ticks == round(DURATION * 1e3)
    return read_csv(tmp_path / name / "log.csv")


def test_the_bus_loop_adds_the_dither_as_the_offline_run_does(tmp_path) -> None:
    cfg = load_config()
    dither = Design(dither_v=0.1, seed=3).dither()
    assert len(dither) == 7
    log = _lockstep(cfg, tmp_path, dither, "run")
    off = run_offline(cfg, RunSpec(plant="control", duration=DURATION, bus_frames=True,
                                   dither=dither)).log.to_log()
    for col in ("y", "u", "theta1_hat"):
        scale = np.max(np.abs(off[col]))
        assert np.max(np.abs(log[col] - off[col])) <= 1e-8 * scale, col
    # the dither is there: the logged command minus the controller's own is the sum of sines
    plain = run_offline(cfg, RunSpec(plant="control", duration=DURATION,
                                     bus_frames=True)).log.to_log()
    d = Dither(dither)
    assert abs(d(0.01)) > 0.01
    assert np.max(np.abs(log["u"] - plain["u"])) > 0.05


def test_the_dither_is_kept_within_the_valve_range(tmp_path) -> None:
    cfg = load_config()
    u_max = cfg.plant.valve.u_max
    big = ((3.0 * u_max, 50.0, 0.5 * math.pi),)  # alone it would ask for 3x the valve's range
    log = _lockstep(cfg, tmp_path, big, "big")
    assert np.max(np.abs(log["u"])) <= u_max
    assert np.max(np.abs(log["u"])) == u_max  # it did reach the limit: the clamp acted


def test_rac_run_takes_the_excitation_dither_and_refuses_one_past_half_the_valve(tmp_path):
    import pytest

    from bench.cli import run
    from bench.cli.main import build_parser
    from bench.errors import ConfigError

    def opts(*extra):
        args = build_parser("run").parse_args(
            ["run", "--mode", "lockstep", "--log", str(tmp_path / "r"), *extra])
        return run.prepare(args)[1]

    assert opts().dither == ()
    d = opts("--dither", "0.2", "--dither-seed", "3").dither
    assert d == Design(dither_v=0.2, seed=3).dither() and len(d) == 7
    with pytest.raises(ConfigError, match="more than half"):
        opts("--dither", "1.0")  # 7 x 1 V > 5 V
