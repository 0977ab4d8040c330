"""`rac sim` and `rac run` as separate processes over udp_multicast, in lockstep.

Lockstep makes the run deterministic, so it must equal the offline run of the same seed with
the bus's frame resolution applied (``RunSpec(bus_frames=True)``), sample for sample, and track
as the offline tests require.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from bench.config import load_config
from bench.logfile import read_csv
from bench.offline import RunSpec, run_offline
from bench.report import summary
from bench.timing import run_latency
from tests.support.hil import sim_and_run

pytestmark = pytest.mark.integration

BUS = ["--interface", "udp_multicast"]


@pytest.mark.parametrize(("plant", "duration", "bound_um", "latency", "controller"),
                         [pytest.param("control", 10.0, 15.0, None, "rac",
                                       marks=pytest.mark.slow),  # 10 s; the three below: 2-3 s
                          pytest.param("full", 3.0, None, None, "rac", marks=pytest.mark.slow),
                          # fast: the RAC at the model's latency, the ARC without
                          ("full", 2.0, None, "model", "rac"), ("full", 2.0, None, None, "arc")])
def test_lockstep_over_the_bus_equals_the_offline_run(tmp_path, plant, duration, bound_um,
                                                      latency, controller):
    """Also at the timing model's latency ([timing], 505 us): each command acts that long
    after its sample, inside the tick, on both sides alike."""
    log_dir = tmp_path / "run"
    lat = ["--latency", latency] if latency else []
    policy = ["--valve-policy", "on-arrival"] if latency else []  # the split inside the tick
    done = sim_and_run(
        [*BUS, "--mode", "lockstep", "--plant", plant, "--seed", "0", *lat, *policy],
        [*BUS, "--mode", "lockstep", "--gains", plant, "--duration", str(duration),
         "--controller", controller, "--log", str(log_dir), "--no-report", *lat],
        tmp_path,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert "sim-exit 0" in done.stdout
    bus = read_csv(log_dir / "log.csv")
    meta = json.loads((log_dir / "meta.json").read_text())
    assert meta["extra"]["ticks"] == round(duration * 1000)
    assert meta["extra"]["rx_bad"] == {}

    cfg = load_config()
    seconds = run_latency(cfg, latency) if latency else 0.0
    assert meta["extra"]["latency_s"] == seconds
    off = run_offline(cfg, RunSpec(plant=plant, controller=controller, state="estimated",
                                   duration=duration, bus_frames=True, latency=seconds,
                                   valve_policy="on-arrival")).log.to_log()
    assert len(bus) == len(off)
    estimates = ("theta1_hat",) if controller == "rac" else ("eta_hat", "block_hat", "fc_hat",
                                                             "lag_hat")
    for col in ("y_d", "y", "p1", "p2", "u", "sigma", *estimates):
        scale = np.max(np.abs(off[col]))
        # equal to the log's printed precision (10 significant digits)
        assert np.max(np.abs(bus[col] - off[col])) <= 1e-8 * scale, col
    if bound_um is not None:
        s = summary(bus)
        assert s["rms_error_second_half_um"] <= bound_um
