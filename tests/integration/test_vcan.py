"""The lockstep closed loop over real SocketCAN `vcan0`, where the kernel has it.

Skipped on machines without vcan0 (these development machines have no CAN in their kernel;
see docs/deploy.md to create it on a laptop). Same checks as over udp_multicast. With
RAC_REQUIRE_VCAN=1 (set by the CI stage that runs it in a VM, docs/ci.md) a missing vcan0
fails instead of skipping.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from bench.config import load_config
from bench.logfile import read_csv
from bench.offline import RunSpec, run_offline
from canbus.factory import open_bus

pytestmark = pytest.mark.integration
REPO = Path(__file__).resolve().parents[2]
VCAN = Path("/sys/class/net/vcan0")
REQUIRE_VCAN = os.environ.get("RAC_REQUIRE_VCAN") == "1"


@pytest.mark.skipif(not VCAN.exists() and not REQUIRE_VCAN,
                    reason="no vcan0 here (modprobe vcan; ip link add ...)")
def test_lockstep_over_vcan0_equals_the_offline_run(tmp_path) -> None:
    assert VCAN.exists(), "RAC_REQUIRE_VCAN=1 but there is no vcan0"
    bus = ["--interface", "socketcan", "--channel", "vcan0"]
    rac = [sys.executable, "-m", "bench.cli.main"]
    # the valve's freshness store in this test's directory (CI's VM has a read-only home)
    env = {**os.environ, "XDG_STATE_HOME": str(tmp_path / "state")}
    sim = subprocess.Popen([*rac, "sim", *bus, "--mode", "lockstep", "--plant", "control"],
                           cwd=REPO, stderr=subprocess.DEVNULL, env=env)
    try:
        _wait_for_the_simulator(sim)
        done = subprocess.run(
            [*rac, "run", *bus, "--mode", "lockstep", "--gains", "control", "--duration", "2",
             "--log", str(tmp_path / "run"), "--no-report"],
            cwd=REPO, capture_output=True, text=True, timeout=300)  # 45-80 s in CI's emulated VM
    finally:
        sim.terminate()
        sim.wait(10)
    assert done.returncode == 0, done.stderr
    assert json.loads((tmp_path / "run" / "meta.json").read_text())["extra"]["ticks"] == 2000
    log = read_csv(tmp_path / "run" / "log.csv")
    off = run_offline(load_config(), RunSpec(plant="control", duration=2.0,
                                             bus_frames=True)).log.to_log()
    assert np.max(np.abs(log["y"] - off["y"])) <= 1e-8 * np.max(np.abs(off["y"]))


def _wait_for_the_simulator(sim: subprocess.Popen, timeout: float = 120.0) -> None:
    """Until the simulator's first frame is on vcan0 (it re-sends its tick every 0.1 s).

    `rac run` waits only 5 s for the first feedback; where Python starts slowly (the CI's
    emulated VM takes 10-20 s to import the simulator) a simulator still starting up is not
    an error of the controller.
    """
    deadline = time.monotonic() + timeout
    with open_bus({"interface": "socketcan", "channel": "vcan0"}) as listener:
        while listener.recv(0.5) is None:
            assert sim.poll() is None, f"rac sim exited with {sim.returncode} before sending"
            assert time.monotonic() < deadline, f"no frame from rac sim on vcan0 in {timeout:g} s"
