"""`rac sim`: the simulator's command line (bus options, a timed run, bad values, SIGTERM)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

from bench.cli.common import bus_mapping
from bench.cli.main import main
from bench.config import BusConfig

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def channel() -> str:
    return f"test-rac-sim-{uuid.uuid4().hex[:8]}"


def test_bus_mapping_overrides_the_config() -> None:
    cfg = BusConfig(interface="socketcan", channel="can0", options={"fd": False})
    assert bus_mapping(cfg, None, None) == {
        "interface": "socketcan", "channel": "can0", "bitrate": 1_000_000, "options": {"fd": False}
    }
    assert bus_mapping(cfg, "socketcan", "can1")["channel"] == "can1"
    other = bus_mapping(cfg, "udp_multicast", None)
    assert other["channel"] is None and other["options"] == {}  # the factory's defaults
    assert bus_mapping(cfg, "virtual", "x")["channel"] == "x"


@pytest.mark.realtime
def test_rac_sim_runs_for_a_duration(channel: str, capsys: pytest.CaptureFixture) -> None:
    argv = ["sim", "--interface", "virtual", "--channel", channel, "--plant", "control",
            "--duration", "0.02", "--sensor-delay", "0.002"]
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert "rac sim: done" in err and "ticks 20" in err


def test_rac_sim_refuses_bad_values(capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit):
        main(["sim", "--watchdog", "0"])
    assert "--watchdog" in capsys.readouterr().err


@pytest.mark.realtime
def test_rac_sim_exits_0_on_sigterm() -> None:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "bench.cli.main", "sim", "--interface", "virtual", "--plant",
         "control", "--mode", "lockstep"],
        cwd=ROOT, env=env, stderr=subprocess.PIPE, text=True,
    )
    try:
        assert proc.stderr is not None
        assert "Ctrl-C to stop" in proc.stderr.readline()  # running, handlers installed
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=20) == 0
        assert "rac sim: stopped" in proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
