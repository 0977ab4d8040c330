"""`rac check`: pre-flight on the bench PC before `rac run`."""

from __future__ import annotations

import argparse
import contextlib

from bench.cli.common import add_bus_args, add_config_arg, bus_settings, positive_float
from bench.config import load_config
from bench.errors import BusError
from bench.preflight import (
    FAIL,
    WARN,
    Check,
    frame_rates,
    loop_timing,
    realtime_rights,
    socketcan_link,
)
from canbus.factory import open_bus
from dbc.codec import Codec


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("check", help="pre-flight: interface, bit rate, frame rates, RT rights, "
                       "compute time and the latency model")
    add_bus_args(p)
    add_config_arg(p)
    p.add_argument("--listen", type=positive_float, default=1.0, metavar="S",
                   help="how long to count frames")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    cfg = load_config(args.config)
    settings = bus_settings(cfg, args)
    checks: list[Check] = []
    if settings["interface"] == "socketcan":
        checks += socketcan_link(settings["channel"] or "can0", settings["bitrate"])
        if cfg.secoc.development_key:
            checks.append(Check("SecOC key", WARN, "the public development key: set your own "
                                "[secoc] key (docs/safety.md)"))
        elif not cfg.secoc.enabled:
            checks.append(Check("SecOC key", WARN, "SecOC off: VALVE_CMD is not authenticated"))
    try:
        bus = open_bus(settings)
    except BusError as exc:
        checks.append(Check("open bus", FAIL, str(exc)))
    else:
        checks.append(Check("open bus", "PASS", f"{settings['interface']} {settings['channel']}"))
        try:
            checks += frame_rates(bus, Codec.load(), args.listen)
        finally:
            with contextlib.suppress(Exception):
                bus.shutdown()
    checks += realtime_rights()
    checks += loop_timing(cfg)
    width = max(len(c.name) for c in checks)
    for c in checks:
        print(f"{c.result:4s}  {c.name:<{width}}  {c.detail}")
    failed = sum(c.result == FAIL for c in checks)
    print(f"\n{'not ready' if failed else 'ready'}: {failed} failed")
    return 1 if failed else 0
