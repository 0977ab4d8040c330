"""`rac sim` and `rac run` as separate processes in real time, 10 s over udp_multicast.

Loose bounds only (the machines are shared and noisy): both run to the end, overruns are
counted and reported, and the loop tracks within 50 um. Tracking is only judged when the two
processes could keep their 1 kHz: with more than 2% overruns on either side the test says so
and skips that one assertion instead of failing on a slow day (timing goals live in
benchmarks/bench_loop.py).
"""

from __future__ import annotations

import json
import re

import pytest
from hil import sim_and_run

from bench.logfile import read_csv
from bench.report import summary

pytestmark = [pytest.mark.integration, pytest.mark.realtime]

BUS = ["--interface", "udp_multicast"]
DURATION = 10.0


def test_realtime_run_over_the_bus(tmp_path) -> None:
    log_dir = tmp_path / "rt"
    done = sim_and_run(
        [*BUS, "--mode", "realtime", "--plant", "control"],
        [*BUS, "--mode", "realtime", "--gains", "control", "--duration", str(DURATION),
         "--log", str(log_dir), "--no-report"],
        tmp_path,
        timeout=120.0,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert "sim-exit 0" in done.stdout
    meta = json.loads((log_dir / "meta.json").read_text())["extra"]
    n = round(DURATION * 1000)
    # it runs to the end: every tick either ran or was counted as an overrun
    assert meta["ticks"] + meta["overruns"] == n
    assert f"{meta['overruns']} overruns" in done.stdout  # reported
    log = read_csv(log_dir / "log.csv")
    assert len(log) == meta["ticks"]
    sim_err = (tmp_path / "sim.err")
    sim_overruns = _sim_overruns(done.stderr + (sim_err.read_text() if sim_err.exists() else ""))
    if meta["overruns"] > 0.02 * n or (sim_overruns or 0) > 0.02 * n:
        pytest.skip(f"machine could not hold 1 kHz (controller {meta['overruns']}, simulator "
                    f"{sim_overruns} overruns of {n}); tracking not judged")
    s = summary(log)
    assert s["rms_error_second_half_um"] <= 50.0


def _sim_overruns(text: str) -> int | None:
    found = re.findall(r"overruns (\d+)", text)
    return int(found[-1]) if found else None
