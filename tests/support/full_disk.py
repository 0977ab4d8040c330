"""A file object that fills up: for disk-full tests without a real disk."""

from __future__ import annotations

from typing import Any


class FullAfter:
    """A file that takes ``limit`` bytes, the last write short, then raises ENOSPC."""

    def __init__(self, f: Any, limit: int) -> None:
        self.f, self.left = f, limit

    def write(self, data: Any) -> int:
        if self.left <= 0:
            raise OSError(28, "No space left on device")
        n = self.f.write(bytes(data)[: self.left])
        self.left -= n
        return n

    def __getattr__(self, name: str) -> Any:
        return getattr(self.f, name)
