"""Argument helpers shared by several subcommands."""

from __future__ import annotations

import argparse
from typing import Any

from bench.config import GAIN_SETS, LATENCY_NAMES, BenchConfig, BusConfig
from bench.offline import CONTROLLERS, STATE_MODES
from rac_core.trajectory import TRAJECTORIES
from sim_bus.latency import VALVE_POLICIES
from sim_bus.plant import PLANT_KINDS


def add_config_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", metavar="FILE", help="TOML file merged over the defaults")


def add_run_args(p: argparse.ArgumentParser, *, controller: bool = True) -> None:
    """Options that choose an offline closed-loop run."""
    p.add_argument("--plant", choices=PLANT_KINDS, default="full",
                   help="plant model (default full)")
    if controller:
        p.add_argument("--controller", choices=CONTROLLERS, default="rac")
    p.add_argument(
        "--state", choices=STATE_MODES, default="estimated",
        help="full: true v, a and pressures (the paper); estimated: Kalman filter (the bench)",
    )
    p.add_argument("--trajectory", choices=sorted(TRAJECTORIES), default=None,
                   help="reference (default from the config: paper-sine)")
    p.add_argument("--waypoints", metavar="CSV",
                   help="reference through the (time [s], position [m]) rows of a CSV file")
    p.add_argument("--duration", type=float, default=10.0, metavar="S")
    p.add_argument("--seed", type=int, default=0, help="sensor-noise seed")
    p.add_argument("--change", action="append", default=[], type=parse_change,
                   metavar="T:NAME=VALUE",
                   help="set a plant parameter during the run, e.g. 5:beta=0.8e9 (repeat)")
    p.add_argument("--gains", choices=GAIN_SETS, default=None,
                   help="gain set (default: the plant's; 'bench': the real-time set)")
    p.add_argument("--latency", type=parse_latency, default=None, metavar="S|model|tick",
                   help="each command reaches the valve S seconds after its sample; "
                   "'model': the [timing] model's latency, 'tick': one tick (default: "
                   "[timing] latency, 0: the paper's loop)")
    p.add_argument("--valve-policy", choices=VALVE_POLICIES, default=None,
                   help="the command acts on arrival or at the valve's next cycle (the next "
                   "sample instant; default: [timing] valve_policy)")
    add_config_arg(p)


def parse_latency(text: str) -> float | str:
    """argparse type of --latency: seconds >= 0, or one of LATENCY_NAMES."""
    if text in LATENCY_NAMES:
        return text
    try:
        value = float(text)
    except ValueError:
        value = -1.0
    if not 0.0 <= value < 1.0:
        raise argparse.ArgumentTypeError(
            f"expected seconds >= 0 or one of {', '.join(LATENCY_NAMES)}, not {text!r}")
    return value


def parse_change(text: str) -> tuple[float, str, float]:
    """'T:NAME=VALUE' -> (T, NAME, VALUE); the plant checks NAME when it applies it."""
    try:
        t, rest = text.split(":", 1)
        name, value = rest.split("=", 1)
        return float(t), name.strip(), float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected T:NAME=VALUE, got {text!r}") from None


def load_run_config(args: argparse.Namespace):
    """The config of an offline run, with --waypoints applied."""
    from bench.config import load_config
    from bench.waypoints import with_waypoints

    cfg = load_config(args.config)
    return with_waypoints(cfg, args.waypoints) if args.waypoints else cfg


def add_cpu_arg(p: argparse.ArgumentParser, what: str = "") -> None:
    """--cpu N, repeatable: the CPUs to pin the process to (``bench.rt.set_affinity``)."""
    p.add_argument("--cpu", type=cpu_number, action="append", default=[], metavar="N",
                   help="pin the process to CPU N (repeat for several)" + what)


def cpu_number(text: str) -> int:
    """argparse type of --cpu: a CPU number (whether this machine has it is checked later)."""
    try:
        n = int(text)
    except ValueError:
        n = -1
    if not 0 <= n < 1 << 20:
        raise argparse.ArgumentTypeError(f"expected a CPU number (0, 1, ...), not {text!r}")
    return n


def add_bus_args(p: argparse.ArgumentParser) -> None:
    """--interface and --channel override the config's [bus] section."""
    p.add_argument("--interface", help="python-can interface: socketcan, virtual, udp_multicast")
    p.add_argument("--channel", help="channel: can0, vcan0, a multicast group, a virtual name")
    p.add_argument("--bitrate", type=int, help="bit rate [bit/s] where the backend sets it")


def bus_mapping(bus: BusConfig, interface: str | None, channel: str | None,
                bitrate: int | None = None) -> dict[str, Any]:
    """The config's [bus] overridden by the flags, as the mapping ``open_bus`` takes.

    A different interface than the config's keeps neither its channel (None: the factory's
    default for that interface) nor its options (they are that backend's keyword arguments).
    """
    same = interface is None or interface == bus.interface
    return {
        "interface": bus.interface if interface is None else interface,
        "channel": channel if channel is not None else (bus.channel if same else None),
        "bitrate": bitrate or bus.bitrate,
        "options": dict(bus.options) if same else {},
    }


def bus_settings(cfg: BenchConfig, args: argparse.Namespace) -> dict[str, Any]:
    """``bus_mapping`` from the --interface, --channel and --bitrate flags."""
    return bus_mapping(cfg.bus, args.interface, args.channel, getattr(args, "bitrate", None))
