"""The valve's SecOC freshness kept across a restart: ``FreshnessStore``.

A valve that keeps its last accepted freshness value (FV) in memory only adopts, after a
restart, a recorded earlier session (its SECOC_SYNC and commands) as a new one. Writing the FV
on every command (1 kHz) would wear a real valve's flash and cost a file write a tick here, so
the store keeps a *reservation*: a value ``RESERVE`` above the last accepted FV, written (to a
temporary file, flushed, renamed over the old one) whenever the accepted FV reaches the one
stored. After a restart the valve restores the stored value as the FV a new session must start
above (``CommandGate.restored_fv``, announced in VALVE_FV): never below anything it accepted
before, at the price of skipping at most ``RESERVE`` values (16 s of commands at 1 kHz, out of
2^40). A missing file is a valve that never ran; an unreadable one is refused (a valve that
cannot tell what it accepted must not guess low).
"""

from __future__ import annotations

import os
from pathlib import Path

RESERVE = 1 << 14  # FVs reserved ahead of the last accepted one per write


class FreshnessStoreError(ValueError):
    """The stored freshness value cannot be read."""


class FreshnessStore:
    """The reserved FV in ``path`` (one decimal number); ``restored`` is what it held at start."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        try:
            text = self.path.read_text(encoding="ascii").strip()
        except FileNotFoundError:
            text = "0"
        except (OSError, UnicodeDecodeError) as exc:
            raise FreshnessStoreError(f"{self.path}: cannot read the valve's freshness: "
                                      f"{exc}") from exc
        try:
            self.restored = int(text)
        except ValueError:
            raise FreshnessStoreError(f"{self.path}: not a freshness value: {text[:40]!r}"
                                      ) from None
        if not 0 <= self.restored < 1 << 64:
            raise FreshnessStoreError(f"{self.path}: freshness {self.restored} out of range")
        self.reserved = self.restored
        self.writes = 0
        self.write_errors = 0  # reservations that could not be written (kept in memory)
        try:  # a place it cannot write is refused before anything runs, not at the first sync
            self._write(self.restored)
        except OSError as exc:
            raise FreshnessStoreError(
                f"{self.path}: cannot keep the valve's freshness there: "
                f"{exc.strerror or exc} (--secoc-state FILE elsewhere, or '' for none)"
            ) from exc

    def accepted(self, fv: int) -> None:
        """An accepted FV: reserve further ahead once it reaches the stored reservation. A
        write that fails (a disk gone full) is counted and the valve goes on, reserved in
        memory: it stops nothing, and after a restart the last written reservation holds."""
        if fv >= self.reserved:
            try:
                self._write(fv + RESERVE)
            except OSError:
                self.reserved = fv + RESERVE
                self.write_errors += 1

    def _write(self, value: int) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_name(self.path.name + ".tmp")
        with open(tmp, "w", encoding="ascii") as f:
            f.write(f"{value}\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, self.path)
        self.reserved = value
        self.writes += 1
