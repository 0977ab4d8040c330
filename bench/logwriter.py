"""The real-time loop's log, written off the hot path.

The loop appends rows to a preallocated :class:`TickLog` (no allocation on the hot path). A
writer thread copies the rows recorded so far to ``log.bin`` every ``flush_s`` as raw float64
(one ``tofile``, no per-row Python), so a killed process leaves a log complete to its last
flush. ``close()`` flushes the rest and writes ``log.csv`` (the loop's columns: its timing
columns in place of the offline truth columns); :func:`read_bin` recovers a log from
``log.bin`` alone.
"""

from __future__ import annotations

import json
import os
import threading
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from bench.logfile import Log, TickLog, write_csv


class LogWriter:
    """Preallocated per-tick log with a background writer thread."""

    def __init__(
        self, out_dir: str | Path, columns: Sequence[str], capacity: int, flush_s: float = 0.1
    ) -> None:
        self.dir = Path(out_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.log = TickLog(capacity, columns)
        self.append = self.log.append  # the hot-path call
        self.flush_s = flush_s
        (self.dir / "log.columns.json").write_text(json.dumps(list(columns)) + "\n")
        self._file = open(self.dir / "log.bin", "wb")  # noqa: SIM115 - closed in close()
        self._written = 0
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, name="log-writer", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(self.flush_s):
            self.flush()

    def flush(self) -> int:
        """Write the rows recorded since the last flush; return how many rows are on disk."""
        with self._lock:
            if self._file.closed:
                return self._written
            n = len(self.log)
            if n > self._written:
                self.log.array()[self._written : n].tofile(self._file)
                self._file.flush()
                os.fsync(self._file.fileno())
                self._written = n
            return self._written

    def close(self, csv: bool = True) -> Path:
        """Stop the thread, flush everything, write log.csv; return its path."""
        self._stop.set()
        self._thread.join()
        self.flush()
        with self._lock:
            self._file.close()
        path = self.dir / "log.csv"
        if csv:
            self.log.write_csv(path)
        return path


def read_bin(out_dir: str | Path) -> Log:
    """The rows a (possibly killed) run got to disk, from log.bin and log.columns.json."""
    d = Path(out_dir)
    columns = json.loads((d / "log.columns.json").read_text())
    raw = np.fromfile(d / "log.bin", dtype=np.float64)
    whole = raw.size // len(columns) * len(columns)  # a torn last row is dropped
    return Log(columns, raw[:whole].reshape(-1, len(columns)))


def bin_to_csv(out_dir: str | Path) -> Path:
    """Write log.csv from log.bin (after a crash, before `rac report`)."""
    log = read_bin(out_dir)
    path = Path(out_dir) / "log.csv"
    write_csv(path, log.columns, log.data)
    return path
