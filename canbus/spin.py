"""The lockstep receive's spin policy: busy-poll while it pays, and only when pinned.

A node waiting for its lockstep peer's answer may busy-poll the bus (``recv_foreign``'s
``spin``) instead of sleeping in ``select``; ``AdaptiveSpin`` backs off while spins miss,
``lockstep_spin`` gives the spin a node should use (docs/architecture.md).
"""

from __future__ import annotations

import os


class AdaptiveSpin:
    """How long the next lockstep receive busy-polls: ``spin_s`` while spinning pays, none for
    a while after spins that ran out.

    A spin that ends without its frame (the peer took longer: it had no CPU, perhaps because
    this process was spinning on it) skips the next ``backoff`` receives, doubling up to
    ``MAX_BACKOFF`` while spins keep missing; a spin that sees its frame halves it. With each
    process on a CPU of its own the peer answers within the spin and nothing is skipped;
    beside other busy work spinning stops after a few misses instead of starving the peer
    (docs/benchmarks.md).
    """

    MAX_BACKOFF = 1024

    def __init__(self, spin_s: float) -> None:
        if not spin_s >= 0.0:
            raise ValueError(f"spin_s must be >= 0, not {spin_s}")
        self.spin_s = spin_s
        self.backoff = 0  # receives skipped after the next miss / 2
        self.hits = 0
        self.misses = 0
        self._skip = 0  # receives left to skip

    def budget(self) -> float:
        """How long the next receive may spin [s] (0: block at once)."""
        if self._skip > 0:
            self._skip -= 1
            return 0.0
        return self.spin_s

    def record(self, hit: bool) -> None:
        """What the last spin did: its frame came (hit), or the spin ran out."""
        if hit:
            self.hits += 1
            self.backoff //= 2
        else:
            self.misses += 1
            self.backoff = min(max(1, 2 * self.backoff), self.MAX_BACKOFF)
            self._skip = self.backoff


def lockstep_spin(spin_s: float) -> AdaptiveSpin:
    """The spin of a lockstep node: ``spin_s`` when this process is pinned to some of the
    machine's CPUs (``--cpu``, taskset), else none. Unpinned, beside other busy work, a
    spinning node takes the CPU its peer needs to answer (docs/benchmarks.md); two nodes as
    threads of one process would fight over the GIL the same way."""
    try:
        pinned = len(os.sched_getaffinity(0)) < (os.cpu_count() or 1)
    except (AttributeError, OSError):
        pinned = False
    return AdaptiveSpin(spin_s if pinned else 0.0)
