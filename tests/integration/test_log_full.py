"""A full disk mid-run: the loop stops safe with its own fault (LOG_WRITE) and exit status,
says why, and every row that got to disk stays readable.

In one process and virtual time (as test_faults_supervisor.py), with ENOSPC injected into
log.bin's file object (a short write, then the error; the real ENOSPC from a tmpfs is in
tests/bench/test_logwriter.py). The writer flushes every 100 rows from the loop's own thread
here, so the tick on which the failure is seen is fixed.
"""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest

import bench.loop
from bench.cli.run import EXIT_LOG_WRITE, exit_code, finish_live, write_meta
from bench.config import load_config
from bench.logwriter import LogWriter, read_bin
from bench.records import LiveRun, read_record
from dbc.enums import ControllerState, FaultCode
from tests.support.full_disk import FullAfter
from tests.support.virtual_bench import received, run_options, virtual_bench

ROW_BYTES = 8 * len(bench.loop.BUS_LOG_COLUMNS)
ROOM_ROWS = 150  # the disk takes 150 rows and a part of the 151st


class FillingWriter(LogWriter):
    """log.bin on a disk with room for ROOM_ROWS rows; flushed every 100 rows, in step."""

    def __init__(self, out_dir, columns, capacity, flush_s=0.1) -> None:
        super().__init__(out_dir, columns, capacity, flush_s=3600.0)
        self._file = FullAfter(self._file, ROOM_ROWS * ROW_BYTES + 7)
        self.append = self._append

    def _append(self, row) -> None:
        self.log.append(row)
        if len(self.log) % 100 == 0:
            self.flush()


def test_a_full_disk_mid_run_stops_safe_with_log_write(tmp_path, monkeypatch) -> None:
    monkeypatch.setattr(bench.loop, "LogWriter", FillingWriter)
    cfg = load_config()
    with virtual_bench(monkeypatch, cfg, tag="test-full") as vb:
        mon = vb.bus()
        opts = run_options(0.4)
        live = LiveRun(tmp_path / "runs/", overwrite=False, n_ticks=400,
                       n_columns=len(bench.loop.BUS_LOG_COLUMNS), report=True)
        run_dir = live.start("run", cfg, ["rac", "run"])
        node = vb.controller(cfg, opts, run_dir)
        result = node.run()
        cmds = [r for r in received(mon) if r.name == "VALVE_CMD"]
    sup = node.sup
    assert sup.state is ControllerState.FAULT and sup.fault is FaultCode.LOG_WRITE
    assert "No space left on device after 150 rows" in sup.message
    trip = next(tr for tr in sup.transitions if tr.to is ControllerState.FAULT)
    assert trip.tick == 200  # seen at the flush of tick 199's row, acted on at the next tick
    assert result.ticks == 400  # the loop runs on, the valve safe
    assert any(c.signals["enable"] for c in cmds if c.ok)  # it did run before the trip
    after = [c for c in cmds if c.ok][-(400 - 200):]
    assert all(c.signals["command"] == 0.0 and c.signals["enable"] == 0 for c in after)
    assert exit_code(node) == EXIT_LOG_WRITE == 6
    # every row that got to disk reads back as the loop logged it
    log = read_bin(run_dir)
    assert len(log) == ROOM_ROWS
    assert np.array_equal(log.data, node.writer.log.array()[:ROOM_ROWS], equal_nan=True)
    assert not (run_dir / "log.csv").exists()
    # the CLI's end: meta.json whole (written beside: here the disk had room for it), the
    # record left incomplete, exit 6
    assert write_meta(run_dir, cfg, opts, node)
    meta = json.loads((run_dir / "meta.json").read_text())["extra"]
    assert meta["fault"] == "LOG_WRITE" and meta["log_error"] == node.writer.error
    assert finish_live(live, node, exit_code(node), True, report_wanted=True) == 6
    assert read_record(run_dir)["complete"] is False


def test_rac_run_on_a_disk_that_fills_mid_run_exits_6_with_its_rows_readable(tmp_path) -> None:
    """The probe of issue 12: `rac run` in lockstep against `rac sim` over udp_multicast in a
    private network namespace, `--log` on a tmpfs (a mount namespace inside it) that `dd`
    fills once log.bin has rows (the free-space check passed at the start: the disk fills
    from outside). Before: the writer thread died, the run stayed RUNNING, exit 1, meta.json
    0 bytes. Now: FAULT LOG_WRITE, exit 6, log.bin's whole rows all readable."""
    import shlex

    from tests.support.hil import REPO, rac
    from tests.support.netns import run_in_netns

    mnt = tmp_path / "mnt"
    mnt.mkdir()
    log = mnt / "run"
    q = shlex.quote
    bus = ("--interface", "udp_multicast")
    sim = rac("sim", *bus, "--mode", "lockstep", "--plant", "control")
    run = rac("run", *bus, "--mode", "lockstep", "--gains", "control", "--duration", "4",
              "--log", str(log), "--no-report")
    check = (f"{q(sys.executable)} -c 'import json, os, sys; from bench.logwriter import "
             f"read_bin; d = sys.argv[1]; print(\"RESULT\", json.dumps({{\"rows\": "
             f"len(read_bin(d)), \"bytes\": os.path.getsize(d + \"/log.bin\"), \"files\": "
             f"sorted(os.listdir(d))}}))' {q(str(log))}")
    inner = (f"mount -t tmpfs -o size=12m tmpfs {q(str(mnt))} || exit 9\n"
             f"{sim} 2>/dev/null & SIM=$!\n"
             f"(while [ ! -s {q(str(log / 'log.bin'))} ]; do sleep 0.01; done; "
             f"dd if=/dev/zero of={q(str(mnt / 'fill'))} bs=64k 2>/dev/null) &\n"
             f"{run} >/dev/null; echo run-exit $?\n"
             f"{check}\nkill -TERM $SIM; wait $SIM\n")
    done = run_in_netns(["unshare", "-m", "sh", "-c", inner], timeout=120.0, cwd=str(REPO))
    if "run-exit" not in done.stdout:
        pytest.skip(f"no mount namespace inside the network namespace: {done.stderr[-300:]}")
    assert "run-exit 6" in done.stdout, done.stdout + done.stderr
    assert "[LOG_WRITE] log write failed: log.bin: No space left on device" in done.stderr
    result = json.loads(done.stdout.split("RESULT ", 1)[1].splitlines()[0])
    assert 0 < result["rows"] == result["bytes"] // ROW_BYTES  # every whole row read back
    assert "run.json" in result["files"] and "log.csv" not in result["files"]
