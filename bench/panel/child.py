"""The panel's own process in ``rac demo --panel``: a hub fed by the demo's tap, served."""

from __future__ import annotations

import contextlib
import os
import sys
from typing import Any

from bench.panel import HOST
from bench.panel.hub import Hub
from bench.panel.server import serve
from bench.panel.sources import read_pipe

NICE = 10


def run_child(conn: Any, port: int, params: list[dict[str, Any]], columns: list[str]) -> None:
    """multiprocessing target (spawn): serve until the demo ends (its pipe closes), at a
    lower CPU priority than the loop's process (SCHED_OTHER at nice +10 whatever the demo runs
    at: the loop wins a contended CPU)."""
    with contextlib.suppress(OSError, AttributeError):  # a real-time demo's policy is not ours
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    with contextlib.suppress(OSError):
        os.nice(NICE)
    hub = Hub("demo", params)
    reader = read_pipe(conn, hub, columns)

    def ready(p: int) -> None:
        print(f"panel: http://{HOST}:{p}/", file=sys.stderr, flush=True)
        conn.send(("ready", p))  # the demo starts its loop only now

    serve(hub, port, ready=ready, stop=lambda: not reader.is_alive())
