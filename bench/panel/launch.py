"""``rac demo --panel``: the panel's process and the tap that feeds it (docs/panel.md).

The web server runs in a process of its own (multiprocessing, spawn: it imports aiohttp,
the demo's process does not); in the demo's process only :class:`DemoTap` runs, a thread
that copies what the loop has logged into a pipe every 40 ms and sends the browser's
requests on its own virtual bus, as `rac ctl` would.
"""

from __future__ import annotations

import contextlib
import multiprocessing
from typing import Any

from bench.cli.panel import live_params
from bench.errors import BenchError
from bench.loop import BUS_LOG_COLUMNS
from bench.panel.sources import DemoTap
from canbus.factory import open_bus

READY_TIMEOUT_S = 30.0


def _child(*args: Any) -> None:
    """The panel process's entry: imports the web server there, not here."""
    from bench.panel.child import run_child

    run_child(*args)


class DemoPanel:
    """The panel process and the tap of one demo run."""

    def __init__(self, node: Any, bus_cfg: dict[str, Any], port: int) -> None:
        ctx = multiprocessing.get_context("spawn")
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_child, name="rac-panel", daemon=True,
                                args=(child, port, live_params(node.cfg), list(BUS_LOG_COLUMNS)))
        self.proc.start()
        child.close()
        # the panel's start-up (its imports, the server) before the loop's first tick
        if not self.conn.poll(READY_TIMEOUT_S) or self.conn.recv()[0] != "ready":
            self.proc.terminate()
            raise BenchError(f"the panel did not start within {READY_TIMEOUT_S:g} s")
        self.bus = open_bus(bus_cfg)
        self.tap = DemoTap(node, self.bus, self.conn, node.cfg.secoc.key_bytes).start()

    def close(self) -> None:
        """The last rows to the panel, then the panel's process ends."""
        self.tap.stop()
        with contextlib.suppress(Exception):
            self.conn.close()
        self.proc.join(5.0)
        if self.proc.is_alive():
            self.proc.terminate()
        with contextlib.suppress(Exception):
            self.bus.shutdown()
