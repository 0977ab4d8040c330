"""`rac panel`: the bench panel in the browser (docs/panel.md).

``--interface I --channel C``: live, as a MONITOR on the bus (`rac run` on the bench, or
`rac sim` + `rac run` anywhere), with the operator's controls (OPERATOR_CMD, signed
PARAM_SET); ``--log DIR``: a recorded run's plots (its log and its CAN trace), no
controls. Serves on 127.0.0.1 (the port printed; ``--port 0``: any free one) until Ctrl-C.
"""

from __future__ import annotations

import argparse
import contextlib
import sys

from bench.cli.common import add_bus_args, add_config_arg, bus_settings, positive_int
from bench.config import BenchConfig, load_config
from bench.errors import BenchError
from bench.live_params import REF_OFFSET
from canbus.factory import open_bus, resolve


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("panel", help="the bench panel in the browser: live on a bus, or a "
                       "recorded run (--log DIR)")
    add_bus_args(p)
    add_config_arg(p)
    p.add_argument("--port", type=int, default=8350, metavar="N",
                   help="TCP port on 127.0.0.1 (default 8350; 0: any free port)")
    p.add_argument("--log", metavar="DIR", help="show a recorded run instead of a bus: its "
                   "directory (log.csv and its CAN trace, if any) or a trace file (.blf, .asc)")
    p.add_argument("--capacity", type=positive_int, default=120_000, metavar="ROWS",
                   help="rows kept for the plots (default 120000: 2 min at 1 kHz)")
    p.set_defaults(func=run)


def live_params(cfg: BenchConfig) -> list[dict]:
    """The [live] parameters as the page lists them (a gain's value: unknown until changed or
    told by the source; the offset starts at 0)."""
    return [{"name": s.name, "min": s.min, "max": s.max, "ramp_s": s.ramp_s,
             "value": 0.0 if s.name == REF_OFFSET else None} for s in cfg.live]


def theta_bounds(cfg: BenchConfig) -> tuple[tuple[float, float], ...]:
    """The RAC's projection box of theta1..3 (eq. 10), from the config, for the bus view."""
    from rac_core.model import theta_from_physical
    from rac_core.rac import ThetaBounds

    nominal = theta_from_physical(cfg.nominal.eta, cfg.nominal.beta, cfg.nominal.b,
                                  cfg.cylinder)
    b = ThetaBounds.around(nominal, cfg.bounds.lower_factor, cfg.bounds.upper_factor)
    return tuple(zip(b.lower, b.upper, strict=True))


def arc_bounds(cfg: BenchConfig) -> dict[str, tuple[float, float]]:
    """The ARC's projection boxes (``ArcController.bounds()``), from the config: its
    ``[arc_bounds]`` around the prior's eta (``[nominal]``, as ``build_controller`` sets it)."""
    return cfg.arc_bounds.boxes(cfg.nominal.eta)


def prepare(args: argparse.Namespace) -> BenchConfig:
    """What is checked before anything is opened: the config, the port, the source."""
    cfg = load_config(args.config)
    if not 0 <= args.port <= 65535:
        raise BenchError(f"--port {args.port}: must be 0..65535")
    if args.log is not None and (args.interface or args.channel):
        raise BenchError("--log shows a recorded run: no --interface/--channel with it")
    return cfg


def run(args: argparse.Namespace) -> int:
    from bench import panel

    cfg = prepare(args)
    panel.require()
    from bench.panel import HOST
    from bench.panel.hub import Hub
    from bench.panel.server import serve
    from bench.panel.sources import BusSource, load_run

    def ready(port: int) -> None:
        print(f"panel: http://{HOST}:{port}/ (Ctrl-C ends it)", file=sys.stderr, flush=True)

    if args.log is not None:
        hub = Hub("log", live_params(cfg), live=False)
        try:
            load_run(args.log, hub, cfg)
        except (OSError, ValueError) as exc:
            raise BenchError(f"--log {args.log}: {exc}") from exc
        serve(hub, args.port, ready)
        return 0
    settings = bus_settings(cfg, args)
    bus = open_bus(settings)
    where = resolve(settings)
    hub = Hub("bus", live_params(cfg), capacity=args.capacity)
    source = BusSource(bus, hub, cfg.secoc.key_bytes, [s.name for s in cfg.live],
                       theta_bounds(cfg), cfg.bus.bitrate, cfg.loop.dt,
                       arc_bounds(cfg)).start()
    print(f"panel: listening on {where.interface} {where.channel}", file=sys.stderr)
    try:
        serve(hub, args.port, ready)
    finally:
        source.stop()
        with contextlib.suppress(Exception):
            bus.shutdown()
    return 0
