"""A small tmpfs for a test: a shell command run inside a user and mount namespace
(``unshare -rm``) with a tmpfs of a given size mounted on a directory, so that "the disk is
full" is a real ENOSPC from the kernel. Skipped, with the reason, where no namespace can be
made."""

from __future__ import annotations

import functools
import shlex
import subprocess
from pathlib import Path

import pytest


@functools.cache
def _why_not() -> str | None:
    try:
        done = subprocess.run(["unshare", "-rm", "sh", "-c", "mount -t tmpfs -o size=64k tmpfs "
                               "/mnt"], capture_output=True, text=True, timeout=30)
    except (OSError, subprocess.SubprocessError) as exc:
        return f"unshare: {exc}"
    return None if done.returncode == 0 else f"unshare -rm / mount tmpfs: {done.stderr.strip()}"


def need_tmpfs() -> None:
    why = _why_not()
    if why is not None:
        pytest.skip(f"no user/mount namespace here: {why}")


def on_tmpfs(mount: Path, size: str, argv: list[str], cwd: Path | None = None,
             timeout: float = 300.0) -> subprocess.CompletedProcess[str]:
    """Run ``argv`` with a ``size`` tmpfs on ``mount`` (an existing empty directory)."""
    need_tmpfs()
    script = (f"mount -t tmpfs -o size={shlex.quote(size)} tmpfs {shlex.quote(str(mount))} && "
              f"exec {' '.join(shlex.quote(a) for a in argv)}")
    return subprocess.run(["unshare", "-rm", "sh", "-c", script], capture_output=True,
                          text=True, timeout=timeout, cwd=cwd)
