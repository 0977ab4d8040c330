"""Reading the bus without one's own echoes: ``drain`` (non-blocking) and ``recv_foreign``.

``udp_multicast`` echoes every frame to its sender (SocketCAN does not), so a node drops the
IDs it sends itself: ``Codec.ids_sent_by(node)`` gives them. Do not use ``bus.set_filters`` for
that on ``udp_multicast``: its filters run in Python inside ``recv``, and a filtered frame
makes ``recv(0)`` return ``None`` while more frames are waiting, which ends a draining loop
early. ``BUS_ERRORS``: what python-can raises when sending or receiving fails.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Collection

import can

from canbus.spin import AdaptiveSpin

#: what python-can raises when sending or receiving fails (bus-off, full queue, link down)
BUS_ERRORS = (can.CanError, OSError)


def recv_foreign(
    bus: can.BusABC, own_ids: Collection[int], timeout: float | None,
    spin: AdaptiveSpin | None = None, now: Callable[[], float] = time.monotonic,
) -> can.Message | None:
    """Next frame not sent by this node, or None after ``timeout`` [s] (0: only if queued).

    With ``spin``, first busy-polls ``bus.recv(0.0)`` for as long as ``spin.budget()`` says
    (never past ``timeout``), then the blocking receive takes the rest of the time; ``spin``
    is told whether the poll caught the frame. A blocking receive sleeps in the
    kernel (``select``) and pays a wake-up when the frame comes; polling sees the frame as
    soon as it is queued, at the cost of a CPU kept busy while waiting. It pays off in
    lockstep, where the peer answers within one tick's work and each tick hands over twice;
    best with each process on a CPU of its own (docs/benchmarks.md). Not for a fixed-rate
    loop, whose waits are timed by its clock, nor for two nodes as threads of one process
    (the spinning one competes for the GIL that the other needs to answer). ``now``: the
    clock of the timeout [s].
    """
    start = now()
    deadline = None if timeout is None else start + timeout
    if spin is not None and (budget := spin.budget()) > 0.0:
        spin_end = start + budget if deadline is None else min(start + budget, deadline)
        recv = bus.recv
        while True:
            msg = recv(0.0)
            if msg is None:
                if now() >= spin_end:
                    break
            elif msg.arbitration_id not in own_ids:
                spin.record(True)
                return msg
        spin.record(False)
        if deadline is not None and spin_end >= deadline:
            return None  # the spin took the whole timeout
    while True:
        remaining = None if deadline is None else max(0.0, deadline - now())
        msg = bus.recv(remaining)
        if msg is None or msg.arbitration_id not in own_ids:
            return msg


def drain(bus: can.BusABC, own_ids: Collection[int], limit: int = 256) -> list[can.Message]:
    """Every queued frame not sent by this node (at most ``limit``), without blocking."""
    out: list[can.Message] = []
    recv = bus.recv
    for _ in range(limit):
        msg = recv(0.0)
        if msg is None:
            break
        if msg.arbitration_id not in own_ids:
            out.append(msg)
    return out
