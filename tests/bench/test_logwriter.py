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
