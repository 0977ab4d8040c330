"""The off-path log: rows reach disk while the run goes on, and a killed run leaves them."""

import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np

from bench.logfile import read_csv
from bench.logwriter import LogWriter, bin_to_csv, read_bin
from tests.support.full_disk import FullAfter


def test_rows_are_flushed_while_running_and_complete_on_close(tmp_path) -> None:
    w = LogWriter(tmp_path, ("t", "x"), 100, flush_s=0.01)
    for k in range(50):
        w.append((k * 1e-3, float(k)))
    deadline = time.monotonic() + 5.0
    while len(read_bin(tmp_path)) < 50 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert len(read_bin(tmp_path)) == 50
    for k in range(50, 80):
        w.append((k * 1e-3, float(k)))
    path = w.close()
    log = read_csv(path)
    assert len(log) == 80
    assert np.array_equal(log["x"], np.arange(80.0))


def test_a_killed_process_leaves_a_log_complete_to_its_last_flush(tmp_path) -> None:
    script = textwrap.dedent(f"""
        import time
        from bench.logwriter import LogWriter
        w = LogWriter({str(tmp_path)!r}, ("t", "x"), 100000, flush_s=0.01)
        k = 0
        while True:
            w.append((k * 1e-3, float(k)))
            k += 1
            if k == 500:
                print("ready", flush=True)
            time.sleep(1e-4)
    """)
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "ready"
    time.sleep(0.1)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    log = read_bin(tmp_path)
    assert len(log) >= 500
    assert np.array_equal(log["x"], np.arange(float(len(log))))  # no gap, no torn row
    assert len(read_csv(bin_to_csv(tmp_path))) == len(log)


def test_a_full_disk_stops_the_writing_and_every_written_byte_stays_readable(tmp_path) -> None:
    """A real ENOSPC: a 64 kB tmpfs in a user/mount namespace, 40 kB of log per flush."""
    from tests.support.tmpfs import on_tmpfs

    mnt = tmp_path / "mnt"
    mnt.mkdir()
    script = textwrap.dedent(f"""
        import json, os
        import numpy as np
        from bench.logwriter import LogWriter, read_bin
        cols = tuple(f"c{{i}}" for i in range(25))
        w = LogWriter({str(mnt)!r}, cols, 2000, flush_s=3600.0)
        rows = []
        for k in range(2000):
            w.append(tuple(float(k * 25 + i) for i in range(25)))
            if k % 200 == 199:
                w.flush()
        path = w.close()
        log = read_bin({str(mnt)!r})
        expect = np.arange(25.0 * len(log)).reshape(-1, 25)
        print(json.dumps({{"error": w.error, "path": path and str(path),
                           "rows": len(log), "on_disk": w.rows_on_disk,
                           "bytes": os.path.getsize({str(mnt)!r} + "/log.bin"),
                           "same": bool(np.array_equal(log.data, expect)),
                           "files": sorted(os.listdir({str(mnt)!r}))}}))
    """)
    done = on_tmpfs(mnt, "64k", [sys.executable, "-c", script])
    assert done.returncode == 0, done.stderr
    import json

    out = json.loads(done.stdout)
    assert out["error"] is not None and "No space left on device" in out["error"]
    assert out["path"] is None  # close() says the log is not whole: no log.csv
    assert 0 < out["rows"] < 2000
    assert out["rows"] == out["on_disk"] == out["bytes"] // (25 * 8)
    assert out["same"]  # every row that got to disk reads back as written
    assert out["files"] == ["log.bin", "log.columns.json"]  # no partial log.csv


def test_a_short_write_then_enospc_keeps_the_whole_rows(tmp_path) -> None:
    w = LogWriter(tmp_path, ("t", "x"), 100, flush_s=3600.0)
    w._file = FullAfter(w._file, 16 * 30 + 5)  # 30 rows and 5 bytes of the 31st
    for k in range(50):
        w.append((k * 1e-3, float(k)))
    assert w.flush() == 0 and w.error is not None
    assert "No space left on device after 30 rows" in w.error
    assert w.close() is None and not (tmp_path / "log.csv").exists()
    log = read_bin(tmp_path)
    assert len(log) == 30 and np.array_equal(log["x"], np.arange(30.0))
