"""Bus factory: a ``can.BusABC`` from one plain config, and reading without one's own echoes.

The config is ``bench.config.BusConfig`` (interface, channel, bitrate, options) or a mapping
with those keys. The bus is built with ``can.Bus(..., ignore_config=True)``: never from
``~/.canrc`` or the environment. The rest of the code sees only ``can.BusABC``.
``udp_multicast`` echoes every frame to its sender (SocketCAN does not), so a node drops the
IDs it sends itself: ``Codec.ids_sent_by(node)`` gives them, ``drain`` and ``recv_foreign``
skip them. Do not use ``bus.set_filters`` for that on ``udp_multicast``: its filters run in
Python inside ``recv``, and a filtered frame makes ``recv(0)`` return ``None`` while more
frames are waiting, which ends a draining loop early.
"""

from __future__ import annotations

import ipaddress
import os
import socket
import time
from collections.abc import Collection, Mapping
from typing import Any, NamedTuple, Protocol

import can

from bench.errors import BusError, ConfigError

#: what python-can raises when sending or receiving fails (bus-off, full queue, link down)
BUS_ERRORS = (can.CanError, OSError)
DEFAULT_BITRATE = 1_000_000
DEFAULT_UDP_GROUP = "239.74.163.2"  # IPv4: the IPv6 default delivers nothing on loopback
DEFAULT_UDP_PORT = 43113
DEFAULT_VIRTUAL_CHANNEL = "rac"
CONFIG_KEYS = ("interface", "channel", "bitrate", "options")
_RESERVED_OPTIONS = frozenset(
    {"interface", "bustype", "channel", "bitrate", "ignore_config", "config_context"}
)


class BusConfigError(ConfigError):
    """The bus configuration is invalid; the message names the key."""


class BusOpenError(BusError):
    """The interface could not be opened (or would send off this host)."""


class BusSettings(Protocol):
    """What the factory reads: ``bench.config.BusConfig`` has these attributes."""

    @property
    def interface(self) -> str: ...
    @property
    def channel(self) -> str | None: ...
    @property
    def bitrate(self) -> int: ...
    @property
    def options(self) -> Mapping[str, Any]: ...


class ResolvedBus(NamedTuple):
    """A checked bus configuration, channel defaulted per interface."""

    interface: str
    channel: str
    bitrate: int
    options: dict[str, Any]


def resolve(config: BusSettings | Mapping[str, Any]) -> ResolvedBus:
    """Check a config (object or mapping with ``CONFIG_KEYS``); BusConfigError names the key.

    ``channel`` defaults per interface: ``udp_multicast`` ``DEFAULT_UDP_GROUP``, ``virtual``
    ``DEFAULT_VIRTUAL_CHANNEL``; ``bitrate`` to 1 Mbit/s; ``options`` (backend kwargs) to none.
    """
    if isinstance(config, Mapping):
        unknown = sorted(set(config) - set(CONFIG_KEYS))
        if unknown:
            raise BusConfigError(f"bus: unknown key(s) {unknown}; known: {list(CONFIG_KEYS)}")
        get = config.get
    else:

        def get(key: str, default: Any = None) -> Any:
            return getattr(config, key, default)

    interface = get("interface")
    channel = get("channel")
    bitrate = get("bitrate", DEFAULT_BITRATE)
    options = get("options") or {}
    if not isinstance(interface, str) or not interface:
        raise BusConfigError(f"bus.interface: expected an interface name, not {interface!r}")
    if channel is not None and not isinstance(channel, str):
        raise BusConfigError(f"bus.channel: expected a string, not {channel!r}")
    if isinstance(bitrate, bool) or not isinstance(bitrate, int) or bitrate <= 0:
        raise BusConfigError(f"bus.bitrate: expected a positive integer, not {bitrate!r}")
    if not isinstance(options, Mapping):
        raise BusConfigError(f"bus.options: expected a table, not {options!r}")
    reserved = sorted(_RESERVED_OPTIONS & set(options))
    if reserved:
        raise BusConfigError(f"bus.options: {reserved} are set by the factory")
    if not channel:
        defaults = {"udp_multicast": DEFAULT_UDP_GROUP, "virtual": DEFAULT_VIRTUAL_CHANNEL}
        if interface not in defaults:
            raise BusConfigError(f"bus.channel: required for interface {interface!r}")
        channel = defaults[interface]
    if interface == "udp_multicast":
        try:
            multicast = ipaddress.ip_address(channel).is_multicast
        except ValueError:
            multicast = False
        if not multicast:
            raise BusConfigError(
                f"bus.channel: udp_multicast needs a multicast group address such as "
                f"{DEFAULT_UDP_GROUP}, not {channel!r}"
            )
        port = options.get("port", DEFAULT_UDP_PORT)
        if isinstance(port, bool) or not isinstance(port, int) or not 0 < port < 65536:
            raise BusConfigError(f"bus.options.port: expected a UDP port, not {port!r}")
    return ResolvedBus(interface, channel, bitrate, dict(options))


def multicast_source_address(group: str, port: int = DEFAULT_UDP_PORT) -> str:
    """Source address the kernel would use towards ``group``; sends nothing (UDP connect)."""
    family = socket.AF_INET6 if ":" in group else socket.AF_INET
    with socket.socket(family, socket.SOCK_DGRAM) as sock:
        sock.connect((group, port))
        return str(sock.getsockname()[0])


def _check_multicast_local(group: str, port: int) -> None:
    """BusOpenError unless multicast to ``group`` cannot leave this host."""
    others = sorted(name for _, name in socket.if_nameindex() if name != "lo")
    if not others:
        return  # a network namespace holding only loopback: nothing to leave through
    try:
        source = multicast_source_address(group, port)
    except OSError as exc:
        source = f"no route ({exc})"
    else:
        if ipaddress.ip_address(source.split("%")[0]).is_loopback:
            return
    raise BusOpenError(
        f"udp_multicast group {group} could leave this host (source {source}, interfaces "
        f"{others}); run it inside a private network namespace holding only loopback with "
        "224.0.0.0/4 routed to lo (docs/can.md), or set multicast_off_host"
    )


def open_bus(
    config: BusSettings | Mapping[str, Any], *, multicast_off_host: bool = False
) -> can.BusABC:
    """Open the bus ``config`` describes; ``BusConfigError`` or ``BusOpenError`` on failure.

    ``udp_multicast`` is refused unless its group cannot leave this host (a private network
    namespace, see ``docs/can.md``) or ``multicast_off_host`` is set.
    """
    cfg = resolve(config)
    if cfg.interface == "udp_multicast" and not multicast_off_host:
        _check_multicast_local(cfg.channel, cfg.options.get("port", DEFAULT_UDP_PORT))
    try:
        return can.Bus(
            channel=cfg.channel,
            interface=cfg.interface,
            bitrate=cfg.bitrate,
            ignore_config=True,
            **cfg.options,
        )
    except (can.CanError, OSError, ImportError, NotImplementedError, TypeError, ValueError) as exc:
        raise BusOpenError(
            f"cannot open CAN interface {cfg.interface!r} on channel {cfg.channel!r}: {exc}"
        ) from exc


class AdaptiveSpin:
    """How long the next lockstep receive busy-polls: ``spin_s`` while spinning pays, none for
    a while after spins that ran out.

    A spin that ends without its frame (the peer took longer: it had no CPU, perhaps because
    this process was spinning on it) skips the next ``backoff`` receives, doubling up to
    ``MAX_BACKOFF`` while spins keep missing; a spin that sees its frame halves it. With each
    process on a CPU of its own the peer answers within the spin and nothing is skipped;
    beside other busy work spinning stops after a few misses instead of starving the peer
    (measured: 6x slower unpinned beside one busy process with a fixed spin).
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
    spinning node takes the CPU its peer needs to answer: measured 1.2-1.6x slower with the
    back-off, 6x with a fixed spin (docs/benchmarks.md); two nodes as threads of one process
    would fight over the GIL the same way."""
    try:
        pinned = len(os.sched_getaffinity(0)) < (os.cpu_count() or 1)
    except (AttributeError, OSError):
        pinned = False
    return AdaptiveSpin(spin_s if pinned else 0.0)


def recv_foreign(
    bus: can.BusABC, own_ids: Collection[int], timeout: float | None,
    spin: AdaptiveSpin | None = None,
) -> can.Message | None:
    """Next frame not sent by this node, or None after ``timeout`` [s] (0: only if queued).

    With ``spin``, first busy-polls ``bus.recv(0.0)`` for as long as ``spin.budget()`` says
    (never past ``timeout``), then the blocking receive takes the rest of the time; ``spin``
    is told whether the poll caught the frame. A blocking receive sleeps in the
    kernel (``select``) and the wake-up when the frame comes costs 20-40 us on the VMs this
    was measured on; polling sees the frame as soon as it is queued, at the cost of a CPU
    kept busy while waiting. It pays off in lockstep, where the peer answers within one
    tick's work (100-140 us a side): each tick hands over twice; best with each process on a
    CPU of its own (docs/benchmarks.md). Not for a fixed-rate loop, whose waits are timed by
    its clock, nor for two nodes as threads of one process (the spinning one competes for
    the GIL that the other needs to answer).
    """
    start = time.monotonic()
    deadline = None if timeout is None else start + timeout
    if spin is not None and (budget := spin.budget()) > 0.0:
        spin_end = start + budget if deadline is None else min(start + budget, deadline)
        recv = bus.recv
        while True:
            msg = recv(0.0)
            if msg is None:
                if time.monotonic() >= spin_end:
                    break
            elif msg.arbitration_id not in own_ids:
                spin.record(True)
                return msg
        spin.record(False)
        if deadline is not None and spin_end >= deadline:
            return None  # the spin took the whole timeout
    while True:
        remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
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
