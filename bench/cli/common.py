"""Argument helpers shared by several subcommands."""

from __future__ import annotations

import argparse
import math
from typing import Any

from bench.config import GAIN_SETS, LATENCY_NAMES, BenchConfig, BusConfig
from bench.config_ranges import VALVE_COMMAND_RANGE
from bench.errors import ConfigError
from bench.offline import CONTROLLERS, STATE_MODES
from rac_core.trajectory import TRAJECTORIES
from sim_bus.latency import VALVE_POLICIES
from sim_bus.plant import check_plant_kind


def add_config_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", metavar="FILE", action="append",
                   help="TOML file merged over the defaults (repeat: each over the ones "
                   "before, e.g. the bench's, an identified plant, tuned gains)")


def add_run_args(p: argparse.ArgumentParser, *, controller: bool = True) -> None:
    """Options that choose an offline closed-loop run."""
    add_plant_arg(p)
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
    p.add_argument("--duration", type=seconds, default=10.0, metavar="S")
    p.add_argument("--seed", type=seed_arg, default=0, help="sensor-noise seed (>= 0)")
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
    p.add_argument("--bus-frames", action="store_true",
                   help="pass every sample and command through its CAN frame's resolution, "
                   "as on the bus (compare with lockstep or a real-time run)")
    add_config_arg(p)


def plant_arg(text: str) -> str:
    """argparse type of --plant: full, control, or fmu:FILE.fmu (the config's [fmu] maps it)."""
    try:
        return check_plant_kind(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_plant_arg(p: argparse.ArgumentParser) -> None:
    """--plant full|control|fmu:FILE.fmu."""
    p.add_argument("--plant", type=plant_arg, default="full", metavar="full|control|fmu:FILE",
                   help="plant model (default full); fmu:FILE.fmu: an FMI 2.0 co-simulation "
                   "FMU, its variables mapped by the config's [fmu] (docs/interop.md)")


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
    """'T:NAME=VALUE' -> (T, NAME, VALUE), both numbers finite and T >= 0; the name and the
    value's range are checked against the plant's parameters by ``RunSpec``."""
    try:
        t_text, rest = text.split(":", 1)
        name, value_text = rest.split("=", 1)
        t, value = float(t_text), float(value_text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected T:NAME=VALUE, got {text!r}") from None
    if not (math.isfinite(t) and t >= 0.0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(
            f"{text!r}: T must be a finite time >= 0 [s] and VALUE a finite number")
    return t, name.strip(), value


#: The longest --duration accepted at parse time [s] (a week); memory is checked at the start.
MAX_DURATION_S = 7 * 86400.0


def seconds(text: str) -> float:
    """argparse type of --duration: finite, > 0 and at most a week [s]."""
    try:
        x = float(text)
    except ValueError:
        x = math.nan
    if not (math.isfinite(x) and 0.0 < x <= MAX_DURATION_S):
        raise argparse.ArgumentTypeError(
            f"expected a duration in seconds, > 0 and <= {MAX_DURATION_S:g}, not {text!r}")
    return x


def whole(text: str, lo: int, hi: int | None, what: str) -> int:
    """``text`` as a whole number within lo..hi (None: no upper end); argparse's
    ArgumentTypeError naming ``what`` otherwise."""
    try:
        n = int(text)
    except ValueError:
        n = lo - 1
    if n < lo or (hi is not None and n > hi):
        raise argparse.ArgumentTypeError(f"expected {what}, not {text!r}")
    return n


def seed_arg(text: str) -> int:
    """argparse type of --seed: a whole number >= 0 (numpy's generators take no other)."""
    return whole(text, 0, None, "a seed, a whole number >= 0")


def rt_priority(text: str) -> int:
    """argparse type of --rt-priority: a SCHED_FIFO priority, 1..99."""
    return whole(text, 1, 99, "a SCHED_FIFO priority 1..99")


def reference_limits(cfg: BenchConfig) -> tuple[float, float]:
    """The fastest (v [m/s], a [m/s^2]) the bench can follow: at the full command without load,
    Q = eta*alpha*u_max*sqrt((ps - pt)/2) (eqs. 3-4, p1 = p2 at the chamber midpoint) and
    v = Q/S (eq. 2, steady); a = S*(ps - pt)/M (eq. 1 at the whole supply difference, without
    b*v and h(t): the most it can give). Mg left out: the cylinder is horizontal."""
    dp = cfg.plant.ps_nominal - cfg.plant.pt_nominal
    u_max = min(cfg.plant.valve.u_max, VALVE_COMMAND_RANGE[1])
    area = cfg.cylinder.area
    v_max = cfg.nominal.eta * cfg.cylinder.alpha * u_max * math.sqrt(dp / 2.0) / area
    return v_max, area * dp / cfg.cylinder.mass


def check_reference(cfg: BenchConfig, trajectory: str | None, duration_s: float) -> None:
    """Refuse, before anything runs, a reference that is not finite, leaves the stroke
    (|y_d| beyond ``[cylinder] stroke`` / 2), asks for more velocity or acceleration than the
    valve and the supply give (``reference_limits``) or, for waypoints, overshoots their own
    range: where and by how much. Sampled every tick (at most 200000 samples). One inside the
    stroke but beyond the soft limit (``[supervisor] position_limit``) runs, and the
    supervisor trips on it (docs/safety.md)."""
    from bench.control_step import build_reference

    ref = build_reference(cfg, trajectory, 0.0)
    half = cfg.cylinder.stroke / 2.0
    v_max, a_max = reference_limits(cfg)
    name = trajectory or cfg.reference.trajectory
    span = _waypoint_range(cfg) if name == "waypoints" else None
    dt = cfg.loop.dt
    n = round(duration_s / dt)
    step = max(1, n // 200_000)
    for k in range(0, n + 1, step):
        t = k * dt
        y, v, a = ref(t)[:3]
        if not (math.isfinite(y) and math.isfinite(v) and math.isfinite(a)):
            raise ConfigError(f"reference {name!r}: y_d, v_d, a_d = {y}, {v}, {a} at t = {t:g} s")
        if abs(y) > half:
            raise ConfigError(
                f"reference {name!r} leaves the stroke (+-{half * 1e3:g} mm, half of "
                f"[cylinder] stroke) at t = {t:g} s: y_d = {y * 1e3:.6g} mm, "
                f"{(abs(y) - half) * 1e3:.6g} mm beyond")
        if span is not None and not span[0] - 1e-9 <= y <= span[1] + 1e-9:
            lo, hi = span
            by = lo - y if y < lo else y - hi
            raise ConfigError(
                f"reference 'waypoints' overshoots its points' range {lo * 1e3:g}..{hi * 1e3:g}"
                f" mm at t = {t:g} s: y_d = {y * 1e3:.6g} mm, {by * 1e3:.6g} mm beyond (the "
                "spline between sparse points with abrupt changes: add points, or "
                "[reference.params.waypoints] method = \"stop\")")
        for what, x, lim, unit in (("a velocity", v, v_max, "m/s"),
                                   ("an acceleration", a, a_max, "m/s^2")):
            if abs(x) > lim:
                raise ConfigError(
                    f"reference {name!r} asks for {what} of {x:.4g} {unit} at t = {t:g} s, "
                    f"beyond the {lim:.4g} {unit} the valve and the supply give (full command, "
                    f"no load: docs/safety.md), by {abs(x) - lim:.4g} {unit}")


def _waypoint_range(cfg: BenchConfig) -> tuple[float, float] | None:
    """(min, max) of the configured waypoints' positions (the blend starts at 0 m too)."""
    params = cfg.reference.params.get("waypoints", {})
    if "file" in params:
        from bench.waypoints import read_waypoints_csv

        positions = read_waypoints_csv(params["file"])[1]
    else:
        positions = [float(y) for y in params.get("positions", ())]
    if not positions:
        return None
    extra = [0.0] if cfg.reference.blend_s > 0.0 else []
    return min(positions + extra), max(positions + extra)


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
    return whole(text, 0, (1 << 20) - 1, "a CPU number (0, 1, ...)")


def add_bus_args(p: argparse.ArgumentParser) -> None:
    """--interface and --channel override the config's [bus] section."""
    p.add_argument("--interface", help="python-can interface: socketcan, virtual, udp_multicast")
    p.add_argument("--channel", help="channel: can0, vcan0, a multicast group, a virtual name")
    p.add_argument("--bitrate", type=positive_int,
                   help="bit rate [bit/s] where the backend sets it")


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


def add_log_format_arg(p: argparse.ArgumentParser) -> None:
    """--log-format csv|mf4|both (default: the config's [log] format)."""
    from bench.mf4log import LOG_FORMATS

    p.add_argument("--log-format", choices=LOG_FORMATS, default=None,
                   help="the run's log: log.csv, log.mf4 (ASAM MDF 4, asammdf: the [mf4] "
                   "extra) or both (default: [log] format, csv)")


def add_record_args(p: argparse.ArgumentParser, flag: str, default: str) -> None:
    """Where the run goes (``bench.records``): ``flag`` DIR, --overwrite, retention."""
    p.add_argument(flag, metavar="DIR", default=default,
                   help="a new run directory, or a parent (an existing directory that is not a "
                   f"run, or a path ending in /) to make a timestamped run directory in "
                   f"(default {default})")
    p.add_argument("--overwrite", action="store_true",
                   help=f"replace the run already in {flag} DIR")
    p.add_argument("--keep-runs", type=positive_int, metavar="N", default=None,
                   help="parent form: keep only the newest N complete runs")
    p.add_argument("--keep-gib", type=gib, metavar="GIB", default=None,
                   help="parent form: keep complete runs within this many GiB, newest first")


def positive_int(text: str) -> int:
    return whole(text, 1, None, "a whole number >= 1")


def positive_float(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        x = math.nan
    if not (math.isfinite(x) and x > 0.0):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, not {text!r}")
    return x


def gib(text: str) -> float:
    """argparse type of --keep-gib: finite, > 0 and at most 1e6 GiB."""
    x = positive_float(text)
    if x > 1e6:
        raise argparse.ArgumentTypeError(f"expected at most 1e6 GiB, not {text!r}")
    return x
