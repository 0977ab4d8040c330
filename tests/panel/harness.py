"""A run for the panel's tests: simulator and controller in virtual time on the `virtual`
bus, paced to about real time by a real sleep per tick (the behaviour stays deterministic:
every tick's timing is virtual), with the panel fed from the bus (a MONITOR, as `rac panel`)
or from the demo's log tap through a pipe (as `rac demo --panel`), served on a free port."""

from __future__ import annotations

import contextlib
import multiprocessing
import threading
import time
from pathlib import Path
from typing import Any

from bench.cli.panel import live_params, theta_bounds
from bench.config import load_config
from bench.loop import BUS_LOG_COLUMNS
from bench.panel import free_port
from bench.panel.hub import Hub
from bench.panel.server import serve
from bench.panel.sources import BusSource, DemoTap, read_pipe
from bench.trace import CanTrace
from tests.support.virtual_bench import run_options, virtual_bench


class _End(KeyboardInterrupt):
    """Ends the run from its peer callback (the loop stops safe on it)."""


class PanelRun:
    """Start with :meth:`start`; ``url``, ``node``, ``hub``; :meth:`close` ends it all."""

    def __init__(self, out_dir: Path, source: str, monkeypatch: Any, pace_s: float = 0.001,
                 duration_s: float = 600.0) -> None:
        self.cfg = load_config()
        self.source = source
        self.pace_s = pace_s
        self._stack = contextlib.ExitStack()  # the bench's buses, closed by close()
        bench = self._stack.enter_context(
            virtual_bench(monkeypatch, self.cfg, plant="full", tag="test-panel"))
        self.clock, self.sim = bench.clock, bench.sim
        ctl_bus, self.panel_bus = bench.bus(), bench.bus()
        opts = run_options(duration_s, "arc", "bench")
        self.events: list[str] = []
        self._end = threading.Event()
        self.opts = opts
        out_dir.mkdir(parents=True, exist_ok=True)
        self.trace = CanTrace(out_dir / "trace.blf")  # as `rac run --trace` records it
        self.node = bench.controller(self.cfg, opts, out_dir, bus=ctl_bus, peer=self._peer,
                                     event=self.events.append, trace=self.trace.record)
        self.hub = Hub("bus" if source == "bus" else "demo", live_params(self.cfg))
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}/"
        self._stop_server = threading.Event()
        self.error: BaseException | None = None

    def _peer(self, now: float) -> None:
        self.sim.realtime_tick(now)
        if self._end.is_set() and not self.node.closing:
            raise _End
        time.sleep(self.pace_s)

    def _run(self) -> None:
        try:
            self.node.run()
        except KeyboardInterrupt:
            pass
        except BaseException as exc:  # shown by close()
            self.error = exc

    def start(self) -> PanelRun:
        names = [s.name for s in self.cfg.live]
        key = self.cfg.secoc.key_bytes
        if self.source == "bus":
            self.feeder: Any = BusSource(self.panel_bus, self.hub, key, names,
                                         theta_bounds(self.cfg)).start()
        else:
            here, there = multiprocessing.Pipe()
            read_pipe(there, self.hub, list(BUS_LOG_COLUMNS))
            self.feeder = DemoTap(self.node, self.panel_bus, here, key).start()
        up = threading.Event()
        self.server = threading.Thread(
            target=serve, args=(self.hub, self.port, lambda p: up.set(), self._stop_server.is_set),
            daemon=True)
        self.server.start()
        assert up.wait(20), "the panel's server did not start"
        self.loop = threading.Thread(target=self._run, daemon=True)
        self.loop.start()
        return self

    def close(self) -> None:
        self._end.set()
        self.loop.join(30)
        self.feeder.stop()
        self._stop_server.set()
        self.server.join(10)
        self._stack.close()
        if self.trace is not None:
            self.trace.close()
            self.trace = None
        if self.error is not None:
            raise self.error
