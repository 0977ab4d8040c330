"""SIGTERM to `rac run` mid-run (lockstep against `rac sim` over udp_multicast, in a namespace).

The run must exit 143, its log.csv must hold every tick meta.json counts, and the last
VALVE_CMD it put on the bus (its own --trace, candump format) must be the safe command with
enable off, after which the simulator holds the valve at zero (docs/safety.md).
"""

from __future__ import annotations

import itertools
import json
import re
import shlex

import can
import pytest

from bench.logfile import read_csv
from dbc.codec import Codec
from dbc.enums import FaultCode
from tests.support.hil import REPO, rac
from tests.support.netns import run_in_netns

pytestmark = [pytest.mark.integration, pytest.mark.realtime]

BUS = ["--interface", "udp_multicast"]
#: what a machine that cannot hold 1 kHz ends in (the supervisor's timing detections)
TIMING_FAULTS = {"NONE", "OVERRUN", "RX_TIMEOUT", "RX_JITTER"}


def _wait_for_log(log_dir) -> str:
    """Shell line: wait (at most 10 s) until `rac run` has flushed ticks to log.bin (0.1 s)."""
    return (f"n=0; while [ ! -s {shlex.quote(str(log_dir / 'log.bin'))} ] && [ $n -lt 200 ];"
            " do sleep 0.05; n=$((n+1)); done\n")


def test_sigterm_mid_run_stops_safely_with_a_complete_log(tmp_path) -> None:
    log_dir = tmp_path / "run"
    trace = tmp_path / "trace.log"
    q = shlex.quote
    sim = rac("sim", *BUS, "--mode", "lockstep", "--plant", "control")
    run = rac("run", *BUS, "--mode", "lockstep", "--gains", "control", "--duration", "60",
              "--log", str(log_dir), "--trace", str(trace), "--no-report")
    script = (
        f"{sim} 2>{q(str(tmp_path / 'sim.err'))} & SIM=$!\n"
        f"{run} 2>{q(str(tmp_path / 'run.err'))} & RUN=$!\n"
        # wait until the run has logged ticks (log.bin is flushed every 0.1 s), then a bit more
        f"{_wait_for_log(log_dir)}"
        "sleep 0.5\n"
        "kill -TERM $RUN; wait $RUN; echo run-exit $?\n"
        "kill -TERM $SIM; wait $SIM; echo sim-exit $?\n"
    )
    done = run_in_netns(["sh", "-c", script], timeout=60.0, cwd=str(REPO))
    err = (tmp_path / "run.err").read_text() if (tmp_path / "run.err").exists() else ""
    assert "run-exit 143" in done.stdout, done.stdout + done.stderr + err
    assert "sim-exit 0" in done.stdout, done.stdout

    meta = json.loads((log_dir / "meta.json").read_text())["extra"]
    log = read_csv(log_dir / "log.csv")
    assert 0 < meta["ticks"] < 60_000  # stopped mid-run ...
    assert len(log) == meta["ticks"]  # ... with every tick it counted in the log
    assert list(log["t"]) == pytest.approx([k * 1e-3 for k in range(len(log))], abs=1e-9)
    assert meta["reason"] == "interrupted" and meta["final_state"] == "SAFE"
    assert meta["fault"] == "OPERATOR_STOP" and "SIGTERM" in meta["fault_message"]
    assert any("STOPPING -> SAFE" in tr for tr in meta["transitions"])
    record = json.loads((log_dir / "run.json").read_text())  # the safe stop completes it
    assert record["complete"] and record["exit_code"] == 143 and record["ticks"] == len(log)

    rx = Codec.load().receiver()
    decoded = [rx.decode(m) for m in can.LogReader(str(trace))]
    cmds = [r for r in decoded if r.name == "VALVE_CMD"]
    status = [r for r in decoded if r.name == "CTRL_STATUS"]
    assert len(cmds) >= meta["ticks"] and all(r.ok for r in cmds)
    assert cmds[-1].signals["enable"] == 0 and cmds[-1].signals["command"] == 0.0
    assert any(r.signals["enable"] == 1 for r in cmds)  # it had been running
    assert status[-1].ok and status[-1].signals["state"] == 5  # SAFE
    assert status[-1].signals["fault_code"] == 8  # OPERATOR_STOP


def _last_valve_cmd(trace) -> dict:
    rx = Codec.load().receiver()
    cmds = [r for r in (rx.decode(m) for m in can.LogReader(str(trace))) if r.name == "VALVE_CMD"]
    assert cmds and all(r.ok for r in cmds)
    return cmds[-1].signals


def test_a_fault_ends_the_run_with_exit_4_and_the_safe_command(tmp_path) -> None:
    """A soft stroke limit of 2 mm against a 10 mm sine: FAULT POSITION_LIMIT mid-run."""
    log_dir, trace, cfg = tmp_path / "run", tmp_path / "trace.log", tmp_path / "tight.toml"
    cfg.write_text("[supervisor]\nposition_limit = 0.002\n")
    sim = rac("sim", *BUS, "--mode", "lockstep", "--plant", "control")
    run = rac("run", *BUS, "--mode", "lockstep", "--gains", "control", "--duration", "1",
              "--config", str(cfg), "--log", str(log_dir), "--trace", str(trace), "--no-report")
    script = (f"{sim} 2>/dev/null & SIM=$!\n{run}; echo run-exit $?\n"
              "kill -TERM $SIM; wait $SIM; echo sim-exit $?\n")
    done = run_in_netns(["sh", "-c", script], timeout=60.0, cwd=str(REPO))
    assert "run-exit 4" in done.stdout, done.stdout + done.stderr
    assert "POSITION_LIMIT" in done.stderr
    meta = json.loads((log_dir / "meta.json").read_text())["extra"]
    assert meta["final_state"] == "FAULT" and meta["fault"] == "POSITION_LIMIT"
    log = read_csv(log_dir / "log.csv")
    assert len(log) == meta["ticks"] == 1000  # ran to its end, safe, every tick logged
    k = int(next(i for i, s in enumerate(log["state"]) if s == 6))  # FAULT
    assert 0 < k < 1000 and abs(log["y"][k]) > 0.002 >= max(abs(log["y"][:k]))
    assert set(log["u"][k:]) == {0.0}
    last = _last_valve_cmd(trace)
    assert last["enable"] == 0 and last["command"] == 0.0


def test_the_simulator_dying_mid_run_gives_safe_and_exit_5(tmp_path) -> None:
    """Lockstep has no clock without the simulator: SAFE (RX_TIMEOUT) after 2 s of silence."""
    log_dir, trace = tmp_path / "run", tmp_path / "trace.log"
    sim = rac("sim", *BUS, "--mode", "lockstep", "--plant", "control")
    run = rac("run", *BUS, "--mode", "lockstep", "--gains", "control", "--duration", "60",
              "--log", str(log_dir), "--trace", str(trace), "--no-report")
    script = (
        f"{sim} 2>/dev/null & SIM=$!\n{run} & RUN=$!\n"
        f"{_wait_for_log(log_dir)}"
        "sleep 0.3; kill -KILL $SIM\n"
        "wait $RUN; echo run-exit $?\n"
    )
    done = run_in_netns(["sh", "-c", script], timeout=60.0, cwd=str(REPO))
    assert "run-exit 5" in done.stdout, done.stdout + done.stderr
    meta = json.loads((log_dir / "meta.json").read_text())["extra"]
    assert meta["final_state"] == "SAFE" and meta["fault"] == "RX_TIMEOUT"
    assert "no frame from the simulator" in meta["fault_message"]
    assert 0 < meta["ticks"] == len(read_csv(log_dir / "log.csv"))
    last = _last_valve_cmd(trace)
    assert last["enable"] == 0 and last["command"] == 0.0


def test_sigkill_mid_run_leaves_the_log_and_the_valve_watchdog_takes_over(tmp_path) -> None:
    """The hardest stop: `rac run` killed with SIGKILL in real time. Nothing of it runs after
    the signal, so its log must be complete up to its last flush (log.bin, 0.1 s), and the
    simulator's valve watchdog (50 ms without a valid command) must drive the valve to 0 V."""
    log_dir = tmp_path / "run"
    q = shlex.quote
    sim = rac("sim", *BUS, "--mode", "realtime", "--plant", "control")
    run = rac("run", *BUS, "--mode", "realtime", "--gains", "control", "--controller", "pid",
              "--duration", "60", "--log", str(log_dir), "--no-report")
    script = (
        f"{sim} 2>{q(str(tmp_path / 'sim.err'))} & SIM=$!\n"
        f"{run} 2>/dev/null & RUN=$!\n"
        f"{_wait_for_log(log_dir)}"
        "sleep 1.0\n"
        "kill -KILL $RUN; wait $RUN; echo run-exit $?\n"
        "sleep 0.5\n"  # the simulator runs on alone
        "kill -TERM $SIM; wait $SIM; echo sim-exit $?\n"
    )
    done = run_in_netns(["sh", "-c", script], timeout=60.0, cwd=str(REPO))
    assert "run-exit 137" in done.stdout, done.stdout + done.stderr
    assert "sim-exit 0" in done.stdout, done.stdout

    from bench.logwriter import read_bin

    log = read_bin(log_dir)  # what reached the disk before the kill
    assert len(log) >= 500  # about a second of running, minus at most one flush period
    t = log["t"]
    assert all(b > a for a, b in itertools.pairwise(t))  # no torn rows: on the 1 ms grid,
    assert all(abs(1e3 * x - round(1e3 * x)) < 1e-6 for x in t)  # in order (an overrun
    assert t[0] < 0.1  # skips a tick, so tick 0 may be missing on a loaded machine)
    running = set(log["state"][-100:]) == {3.0}  # the premise: it was RUNNING when killed

    sim_err = (tmp_path / "sim.err").read_text()
    trips = [int(x) for x in _numbers_after(sim_err, "watchdog trips ")]
    assert trips and trips[-1] >= 1, sim_err[-500:]  # the watchdog took the valve to 0 V
    held = re.findall(r" u +([+-]\d+\.\d+) V", sim_err)
    assert held and float(held[-1]) == 0.0, sim_err[-500:]  # and holds it there
    if not running:
        faults = {FaultCode(int(f)).name for f in log["fault"][-100:]}
        assert faults <= TIMING_FAULTS, faults  # any other fault is a failure
        pytest.skip(f"the machine could not hold 1 kHz: the run had left RUNNING ({faults}) "
                    "before the kill; log and watchdog checked, the RUNNING case not")


def _numbers_after(text: str, label: str) -> list[str]:
    return re.findall(re.escape(label) + r"(\d+)", text)
