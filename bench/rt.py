"""Real-time process setup where permitted: SCHED_FIFO, locked memory, CPU affinity, timer slack.

Each step reports what it did or why it could not; nothing here is fatal, the caller decides.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
from collections.abc import Iterable
from dataclasses import dataclass

MCL_CURRENT, MCL_FUTURE = 1, 2
PR_SET_TIMERSLACK = 29


@dataclass(frozen=True, slots=True)
class RtStep:
    what: str
    ok: bool
    detail: str


def _libc() -> ctypes.CDLL | None:
    name = ctypes.util.find_library("c")
    return ctypes.CDLL(name, use_errno=True) if name else None


def set_affinity(cpus: Iterable[int]) -> RtStep:
    """Pin this process (and the threads it starts from now on) to ``cpus``.

    The kernel keeps those of ``cpus`` that exist and are allowed (the detail says when some
    were dropped); with none of them it refuses, and the detail says why and which CPUs the
    process stays on. Never raises.
    """
    want = sorted(set(cpus))
    try:
        os.sched_setaffinity(0, want)
        got = sorted(os.sched_getaffinity(0))
    except (OSError, ValueError, OverflowError, AttributeError) as exc:
        why = getattr(exc, "strerror", None) or str(exc)
        try:
            allowed = f"; it stays on CPUs {sorted(os.sched_getaffinity(0))}"
        except (OSError, AttributeError):
            allowed = ""
        return RtStep("affinity", False, f"CPUs {want} refused: {why}{allowed}")
    if got != want:
        return RtStep("affinity", True, f"CPUs {got}; of {want} asked, the rest are not available")
    return RtStep("affinity", True, f"CPUs {got}")


def setup_realtime(
    priority: int = 80, cpus: tuple[int, ...] = (), lock_memory: bool = True
) -> list[RtStep]:
    """Try each real-time measure; return one RtStep per measure."""
    steps: list[RtStep] = []
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        steps.append(RtStep("SCHED_FIFO", True, f"priority {priority}"))
    except (PermissionError, OSError, AttributeError) as exc:
        steps.append(RtStep("SCHED_FIFO", False, f"{exc} (needs root or an rtprio limit)"))
    libc = _libc()
    if lock_memory:
        if libc is not None and libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0:
            steps.append(RtStep("mlockall", True, "current and future pages locked"))
        else:
            err = ctypes.get_errno() if libc is not None else 0
            steps.append(RtStep("mlockall", False, f"{os.strerror(err)} (raise memlock limit)"))
    if cpus:
        steps.append(set_affinity(cpus))
    if libc is not None and libc.prctl(PR_SET_TIMERSLACK, 1, 0, 0, 0) == 0:
        steps.append(RtStep("timer slack", True, "1 ns"))
    else:
        steps.append(RtStep("timer slack", False, "prctl(PR_SET_TIMERSLACK) refused"))
    return steps


class NoGc:
    """Context manager: collect and freeze the heap, then no garbage collection inside."""

    def __enter__(self) -> NoGc:
        gc.collect()
        gc.freeze()
        self._was = gc.isenabled()
        gc.disable()
        return self

    def __exit__(self, *exc: object) -> None:
        if self._was:
            gc.enable()
        gc.unfreeze()


def describe(steps: list[RtStep]) -> str:
    """One line for the console: what real-time measures are in force."""
    return "; ".join(f"{s.what}: {'ok' if s.ok else 'no'} ({s.detail})" for s in steps)
