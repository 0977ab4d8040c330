"""A plant whose physics blows up mid-run (issue 12, item 3): the run stops at that tick with a
message that says when and what, and keeps what it logged before it.

The config loader refuses a 1e-12 kg mass before anything runs (tests/bench/test_config_ranges.py);
these build the parameters past it, as an API caller or a range still too wide could.
"""

from __future__ import annotations

import dataclasses
import json
import math
import uuid

import numpy as np
import pytest

from bench.cli import simulate
from bench.cli.main import main
from bench.config import load_config
from bench.logfile import read_csv
from bench.offline import RunSpec, run_offline
from dbc.codec import Codec
from sim_bus.diverged import PlantDiverged
from sim_bus.node import SimNode
from sim_bus.plant import make_plant
from sim_bus.sensors import SensorModel
from tests.support.vbus import open_virtual


def _featherweight():
    cfg = load_config(None)
    return dataclasses.replace(cfg, plant=dataclasses.replace(cfg.plant, mass=1e-12))


def test_a_sensor_reports_a_position_that_is_not_finite_as_it_is() -> None:
    s = SensorModel()
    assert math.isnan(s.position(math.nan))  # was: ValueError from math.floor(nan)
    assert s.position(math.inf) == math.inf
    assert s.position(1.2346e-3) == pytest.approx(1.235e-3, abs=1e-12)  # still quantised


@pytest.mark.parametrize("plant", ["full", "control"])
def test_offline_stops_at_the_tick_the_plant_diverges_and_keeps_the_ticks_before(plant) -> None:
    with pytest.raises(PlantDiverged) as info:
        run_offline(_featherweight(), RunSpec(plant=plant, duration=0.5))
    exc = info.value
    assert exc.exit_code == 8
    assert f"tick {exc.tick}" in str(exc) and "diverged" in str(exc)
    log = exc.partial.log
    assert len(log) == exc.tick >= 1  # every tick before it
    assert np.isfinite(log.array()[:, [log.columns.index(c) for c in ("t", "y_true")]]).all()
    assert exc.partial.extra["diverged"] == str(exc)


def test_rac_simulate_writes_the_ticks_before_and_exits_8(tmp_path, monkeypatch, capsys) -> None:
    monkeypatch.setattr(simulate, "load_run_config", lambda args: _featherweight())
    out = tmp_path / "run"
    code = main(["simulate", "--duration", "0.5", "--out", str(out), "--no-plots"])
    err = capsys.readouterr().err
    assert code == 8
    assert "diverged at tick" in err and str(out) in err
    assert "Traceback" not in err
    run = json.loads((out / "run.json").read_text())
    assert run["exit_code"] == 8 and "diverged" in run["error"]
    log = read_csv(out / "log.csv")
    assert len(log) == run["ticks"] >= 1
    meta = json.loads((out / "meta.json").read_text())
    assert "diverged" in meta["extra"]["diverged"]


def test_the_simulator_node_stops_on_a_diverged_plant_and_says_so() -> None:
    cfg = _featherweight()
    channel = f"test-diverged-{uuid.uuid4().hex[:8]}"
    bus = open_virtual(channel)
    node = SimNode(bus, make_plant("control", cfg.plant), Codec.load(), mode="realtime",
                   dt=1e-3, spin_s=0.0)
    ctrl = open_virtual(channel)
    codec = Codec.load()
    ctrl.send(codec.encode_valve_command(5.0))
    try:
        reason = node.run(max_ticks=200)
    finally:
        bus.shutdown()
        ctrl.shutdown()
    assert reason == "diverged"
    assert node.diverged is not None and node.diverged.tick == node.k < 200
    assert "diverged" in str(node.diverged)
