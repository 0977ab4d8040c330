"""The real-time loop's log, written off the hot path.

The loop appends rows to a preallocated :class:`TickLog` (no allocation on the hot path). A
writer thread copies the rows recorded so far to ``log.bin`` every ``flush_s`` as raw float64
(one ``tofile``, no per-row Python), so a killed process leaves a log complete to its last
flush. ``close()`` flushes the rest and writes ``log.csv`` (the loop's columns: its timing
columns in place of the offline truth columns; through a temporary file: whole or absent);
:func:`read_bin` recovers a log from ``log.bin`` alone. A write that fails (a full disk, an I/O
error) stops the writing: ``error`` says why, ``log.bin`` keeps every byte that got to disk (a
torn last row is dropped on reading), and the loop stops safe on it (``FaultCode.LOG_WRITE``).
"""

from __future__ import annotations

import contextlib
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
        # unbuffered: a short write on a full disk shows, and what was written is on disk
        self._file = open(self.dir / "log.bin", "wb", buffering=0)  # noqa: SIM115 - close()
        self._written = 0
        self.error: str | None = None  # why writing stopped (None: it did not)
        self.bytes_written = 0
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
            if n > self._written and self.error is None:
                try:
                    self._write(memoryview(self.log.array()[self._written : n]).cast("B"))
                    os.fsync(self._file.fileno())
                except OSError as exc:
                    self._fail(f"log.bin: {exc.strerror or exc} after {self.rows_on_disk} rows")
                    return self._written
                self._written = n
            return self._written

    def _write(self, data: memoryview) -> None:
        while data:
            n = self._file.write(data)
            if not n:  # a short write of nothing: the disk is full
                raise OSError(28, os.strerror(28))
            self.bytes_written += n
            data = data[n:]

    def _fail(self, why: str) -> None:
        self.error = why
        with contextlib.suppress(OSError):
            self._file.close()

    @property
    def rows_on_disk(self) -> int:
        """Whole rows in log.bin."""
        return self.bytes_written // (8 * len(self.log.columns))

    def close(self, csv: bool = True) -> Path | None:
        """Stop the thread, flush everything, write log.csv; return its path (None when
        writing failed: ``error`` says why, log.bin holds what got to disk)."""
        self._stop.set()
        self._thread.join()
        self.flush()
        with self._lock, contextlib.suppress(OSError):
            self._file.close()
        path = self.dir / "log.csv"
        if not csv:
            return path
        if self.error is None:
            try:
                write_csv_whole(path, self.log.columns, self.log.array())
            except OSError as exc:
                self.error = f"log.csv: {exc.strerror or exc} (log.bin is complete)"
        return None if self.error else path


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
    write_csv_whole(path, log.columns, log.data)
    return path


def write_csv_whole(path: Path, columns: Sequence[str], data: np.ndarray) -> None:
    """``write_csv`` through a temporary file and a rename: the CSV is whole or absent."""
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        write_csv(tmp, columns, data)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
