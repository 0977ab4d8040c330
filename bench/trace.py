"""Optional raw CAN trace of a run, in any python-can log format (candump .log, .asc, .blf).

The loop hands each frame to :meth:`CanTrace.record` (a queue put); a thread writes them
with ``can.Logger``, whose format follows the file extension. A frame the writer cannot
take is counted (``lost``, with the first ``error``), never silently the end of the trace.
"""

from __future__ import annotations

import copy
import queue
import threading
from pathlib import Path

import can
from can.util import channel2int

FORMATS = (".log", ".asc", ".blf", ".csv", ".trc")
BLF_CHANNEL_MAX = 0xFFFE  # python-can writes channel + 1 into a 16-bit field


class CanTrace:
    """Frames in, trace file out, off the hot path."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if self.path.suffix not in FORMATS:
            raise ValueError(f"trace file must end in one of {FORMATS}, not {self.path.name}")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._q: queue.SimpleQueue[can.Message | None] = queue.SimpleQueue()
        self._logger = can.Logger(str(self.path))
        self._blf = self.path.suffix == ".blf"
        self.written = self.lost = 0
        self.error: str | None = None  # the first frame the writer refused, and why
        self.record = self._q.put  # the hot-path call
        self._thread = threading.Thread(target=self._run, name="can-trace", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while (msg := self._q.get()) is not None:
            if self._blf:
                msg = _blf_channel(msg)
            try:
                self._logger.on_message_received(msg)
            except Exception as exc:  # any writer failure is counted, not the end of the trace
                self.lost += 1
                if self.error is None:
                    self.error = f"{type(exc).__name__}: {exc}"
            else:
                self.written += 1

    def close(self) -> None:
        self._q.put(None)
        self._thread.join()
        self._logger.stop()

    def problem(self) -> str | None:
        """One line for the operator when frames were lost, else None."""
        if not self.lost:
            return None
        return (f"trace {self.path}: {self.lost} of {self.lost + self.written} frames not "
                f"written ({self.error})")


def _blf_channel(msg: can.Message) -> can.Message:
    """BLF holds a channel number, not a name: python-can takes the name's trailing digits
    (``rac-demo-41781`` -> 41781), which may not fit; such a frame is written on the
    default channel instead."""
    number = channel2int(msg.channel)
    if number is None or number <= BLF_CHANNEL_MAX:
        return msg
    out = copy.copy(msg)
    out.channel = None
    return out
