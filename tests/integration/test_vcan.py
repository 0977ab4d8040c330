"""The lockstep closed loop over real SocketCAN `vcan0`, where the kernel has it.

Skipped on machines without vcan0 (these development machines have no CAN in their kernel;
see docs/deploy.md to create it on a laptop). Same checks as over udp_multicast.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bench.config import load_config
from bench.logfile import read_csv
from bench.offline import RunSpec, run_offline

pytestmark = pytest.mark.integration
REPO = Path(__file__).resolve().parents[2]
VCAN = Path("/sys/class/net/vcan0")


@pytest.mark.skipif(not VCAN.exists(), reason="no vcan0 here (modprobe vcan; ip link add ...)")
def test_lockstep_over_vcan0_equals_the_offline_run(tmp_path) -> None:
    bus = ["--interface", "socketcan", "--channel", "vcan0"]
    rac = [sys.executable, "-m", "bench.cli.main"]
    sim = subprocess.Popen([*rac, "sim", *bus, "--mode", "lockstep", "--plant", "control"],
                           cwd=REPO, stderr=subprocess.DEVNULL)
    try:
        done = subprocess.run(
            [*rac, "run", *bus, "--mode", "lockstep", "--gains", "control", "--duration", "2",
             "--log", str(tmp_path), "--no-report"],
            cwd=REPO, capture_output=True, text=True, timeout=120)
    finally:
        sim.terminate()
        sim.wait(10)
    assert done.returncode == 0, done.stderr
    assert json.loads((tmp_path / "meta.json").read_text())["extra"]["ticks"] == 2000
    log = read_csv(tmp_path / "log.csv")
    off = run_offline(load_config(), RunSpec(plant="control", duration=2.0,
                                             bus_frames=True)).log.to_log()
    assert np.max(np.abs(log["y"] - off["y"])) <= 1e-8 * np.max(np.abs(off["y"]))
