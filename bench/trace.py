"""Optional raw CAN trace of a run, in any python-can log format (candump .log, .asc, .blf).

The loop hands each frame to :meth:`CanTrace.record` (a queue put); a thread writes them
with ``can.Logger``, whose format follows the file extension.
"""

from __future__ import annotations

import queue
import threading
from pathlib import Path

import can

FORMATS = (".log", ".asc", ".blf", ".csv", ".trc")


class CanTrace:
    """Frames in, trace file out, off the hot path."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if self.path.suffix not in FORMATS:
            raise ValueError(f"trace file must end in one of {FORMATS}, not {self.path.name}")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._q: queue.SimpleQueue[can.Message | None] = queue.SimpleQueue()
        self._logger = can.Logger(str(self.path))
        self.record = self._q.put  # the hot-path call
        self._thread = threading.Thread(target=self._run, name="can-trace", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while (msg := self._q.get()) is not None:
            self._logger.on_message_received(msg)

    def close(self) -> None:
        self._q.put(None)
        self._thread.join()
        self._logger.stop()
