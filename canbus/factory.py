"""Bus factory: a ``can.BusABC`` from one plain config, checked.

The config is ``bench.config.BusConfig`` (interface, channel, bitrate, options) or a mapping
with those keys. The bus is built with ``can.Bus(..., ignore_config=True)``: never from
``~/.canrc`` or the environment. The rest of the code sees only ``can.BusABC``.
``udp_multicast`` is refused where its group could leave this host.
"""

from __future__ import annotations

import ipaddress
import socket
from collections.abc import Mapping
from typing import Any, NamedTuple, Protocol

import can

from canbus.errors import BusError, ConfigError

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
