"""The ARC's estimates over the bus (CTRL_TELEM_ARC, and eta_hat in CTRL_TELEM_PHYS): the
controller sends them, the panel's bus view places each within its box (docs/panel.md)."""

from __future__ import annotations

import math

import pytest

from bench.cli.panel import arc_bounds, theta_bounds
from bench.config import load_config
from bench.control_step import build_controller
from bench.panel.feed import INDEX
from bench.panel.hub import Hub
from bench.panel.sources import BusFrames
from bench.slow_frames import SlowFrames
from dbc.codec import Codec

CFG = load_config()
P = (40e5, 30e5, 70e5, 1e5)


def _telemetry(kind: str, gains: str) -> tuple[float, ...]:
    law = build_controller(CFG, kind, gains)
    law.reset(0.0)
    for _ in range(3):
        law.update((0.0, 0.01, 0.0, 0.0), (0.0, 0.01, 0.0), P, 1e-3)
    return law.telemetry()


def _sent(kind: str, gains: str) -> dict[str, dict[str, float]]:
    """The telemetry frames of one 100 ms cycle, decoded, by name."""
    codec = Codec.load()
    slow, rx = SlowFrames(codec, 1e-3), codec.receiver()
    tel = _telemetry(kind, gains)
    out = {}
    for k in range(100):
        for msg in slow.telemetry(k, 1e-6, tel):
            r = rx.decode(msg)
            assert r.ok
            out[r.name] = r.signals
    return out


def test_each_controller_sends_the_estimates_it_has() -> None:
    arc = _sent("arc", "bench")
    assert set(arc) == {"CTRL_TELEM_TRACK", "CTRL_TELEM_PHYS", "CTRL_TELEM_ARC"}
    tel = _telemetry("arc", "bench")
    assert arc["CTRL_TELEM_ARC"]["block_hat"] == pytest.approx(tel[7], abs=1e-4)
    assert arc["CTRL_TELEM_ARC"]["fc_hat"] == pytest.approx(tel[8], abs=0.01)
    assert arc["CTRL_TELEM_ARC"]["lag_hat"] == pytest.approx(tel[10], abs=1e-7)
    assert arc["CTRL_TELEM_PHYS"]["eta_hat"] == pytest.approx(tel[4], abs=2e-11)
    assert set(_sent("rac", "control")) == {"CTRL_TELEM_TRACK", "CTRL_TELEM_THETA",
                                            "CTRL_TELEM_PHYS"}
    assert set(_sent("pid", "control")) == {"CTRL_TELEM_TRACK"}


def test_the_bus_view_places_the_arc_s_estimates_in_their_boxes() -> None:
    codec = Codec.load()
    hub = Hub("bus")
    bounds = arc_bounds(CFG)
    frames = BusFrames(hub, [], theta_bounds(CFG), arc_bounds=bounds)
    hub.est_labels = ["theta1_hat", "theta2_hat", "theta3_hat"]
    version = hub.meta_version

    def feed(name: str, signals: dict) -> None:
        frames.frame(codec.encode(name, signals, saturate=True), 0.0)

    feed("CTRL_TELEM_THETA", {"theta1_hat": 1.0, "theta2_hat": 1e4, "theta3_hat": 1.0})
    feed("CTRL_TELEM_ARC", {"block_hat": 2.0, "fc_hat": 45.0, "lag_hat": 1.5e-3})
    feed("CTRL_TELEM_PHYS", {"eta_hat": 2.5e-7, "beta_hat": 1.7e9, "b_hat": 400.0})
    feed("CTRL_TELEM_THETA", {"theta1_hat": 1.0, "theta2_hat": 1e4, "theta3_hat": 1.0})  # ignored
    row = frames._row
    assert list(bounds) == ["eta_h", "block_h", "fc_h", "d_h", "lag_h"]
    assert hub.est_labels == ["eta_hat", "block_hat", "fc_hat", "d_hat", "lag_hat"]
    assert hub.meta_version == version + 1  # the browsers get the new names
    names = list(bounds)

    def slot(name: str) -> float:
        return row[INDEX[f"est{names.index(name) + 1}"]]

    for name, value in (("block_h", 2.0), ("fc_h", 45.0), ("lag_h", 1.5e-3), ("eta_h", 2.5e-7)):
        lo, hi = bounds[name]
        assert slot(name) == pytest.approx((value - lo) / (hi - lo), abs=1e-3), name
    assert math.isnan(slot("d_h"))  # not on the bus
