"""canbus.factory: buses from a plain config, clear errors."""

from __future__ import annotations

import socket
from typing import Any

import can
import pytest

from bench.config import BusConfig
from bench.errors import BusError, ConfigError
from canbus import factory
from canbus.factory import (
    DEFAULT_UDP_GROUP,
    DEFAULT_VIRTUAL_CHANNEL,
    BusConfigError,
    BusOpenError,
    open_bus,
    resolve,
)


def test_virtual_bus_from_a_mapping_ignores_canrc_and_environment(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Any
) -> None:
    (tmp_path / ".canrc").write_text("[default]\ninterface = udp_multicast\nbitrate = 125000\n")
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setenv("CAN_INTERFACE", "udp_multicast")
    monkeypatch.setenv("CAN_CHANNEL", "239.1.1.1")
    monkeypatch.setenv("CAN_CONFIG", '{"interface": "udp_multicast"}')
    with open_bus({"interface": "virtual", "channel": "t_factory"}) as bus:
        assert isinstance(bus, can.interfaces.virtual.VirtualBus)
        assert bus.channel_info.endswith("t_factory")


def test_bench_config_object_is_accepted() -> None:
    with open_bus(BusConfig(interface="virtual", channel="t_cfg", options={})) as bus:
        assert bus.channel_info.endswith("t_cfg")


def test_channel_defaults() -> None:
    assert resolve({"interface": "virtual"}).channel == DEFAULT_VIRTUAL_CHANNEL
    resolved = resolve({"interface": "udp_multicast"})
    assert resolved.channel == DEFAULT_UDP_GROUP == "239.74.163.2"
    assert resolved.bitrate == 1_000_000 and resolved.options == {}


@pytest.mark.parametrize(
    ("config", "match"),
    [
        ({"interface": "virtual", "chanel": "x"}, "unknown key"),
        ({"interface": ""}, "bus.interface"),
        ({"interface": "virtual", "bitrate": 0}, "bus.bitrate"),
        ({"interface": "virtual", "bitrate": True}, "bus.bitrate"),
        ({"interface": "virtual", "channel": 3}, "bus.channel"),
        ({"interface": "virtual", "options": {"channel": "x"}}, "set by the factory"),
        ({"interface": "virtual", "options": ["x"]}, "bus.options"),
        ({"interface": "socketcan"}, "bus.channel: required"),
        ({"interface": "udp_multicast", "channel": "rac"}, "multicast group address"),
        ({"interface": "udp_multicast", "options": {"port": "x"}}, "bus.options.port"),
    ],
)
def test_bad_config_names_the_key(config: dict[str, Any], match: str) -> None:
    with pytest.raises(BusConfigError, match=match) as info:
        open_bus(config)
    assert isinstance(info.value, ConfigError)


def test_unknown_interface_gives_bus_open_error() -> None:
    with pytest.raises(BusOpenError, match="'no_such_interface' on channel 'x'") as info:
        open_bus({"interface": "no_such_interface", "channel": "x"})
    assert isinstance(info.value, BusError)


def test_socketcan_without_kernel_support_gives_bus_open_error() -> None:
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except (OSError, AttributeError):
        pass
    else:
        pytest.skip("this kernel has SocketCAN; no missing-interface error to see")
    with pytest.raises(BusOpenError, match=r"socketcan.*can0"):
        open_bus({"interface": "socketcan", "channel": "can0"})


def test_udp_multicast_refused_when_it_could_leave_the_host(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """No socket is opened: the route check comes first (and itself sends nothing)."""
    monkeypatch.setattr(socket, "if_nameindex", lambda: [(1, "lo"), (2, "eth0")])
    monkeypatch.setattr(factory, "multicast_source_address", lambda group, port: "192.0.2.2")

    def no_bus(**kwargs: Any) -> None:
        raise AssertionError("can.Bus must not be called")

    monkeypatch.setattr(can, "Bus", no_bus)
    with pytest.raises(BusOpenError, match="could leave this host"):
        open_bus({"interface": "udp_multicast"})
