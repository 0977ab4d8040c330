"""Parameter changes end to end: PARAM_SYNC/PARAM_SET (scripted and from `rac ctl set`) to the
real loop and the simulator, in one process and virtual time on the `virtual` bus.

A gain within its bounds is ramped in and logged with its tick; one outside them, one in the
wrong state, one with a bad tag and a replayed session are refused, each answered by
PARAM_ACK and logged; the reference offset moves smoothly (no step in y_d).
"""

from __future__ import annotations

import csv
from collections.abc import Callable

import can
import numpy as np

from bench.cli import ctl
from bench.cli.main import main
from bench.config import load_config
from dbc.codec import Codec
from dbc.enums import ControllerState, OperatorRequest, ParamResult
from dbc.param_auth import ParamSigner, decode_ack
from tests.support.operator_loop import run_operator_loop as run_operator

KEY = load_config().secoc.key_bytes
NAMES = tuple(s.name for s in load_config().live)


def _run(tmp_path, monkeypatch, duration: float, script: dict[int, Callable[[str], None]]
         ) -> dict:
    """test_operator's run (operator mode, virtual time), with the decisions and acks."""
    out = run_operator(tmp_path, monkeypatch, duration, script)
    with (tmp_path / "run" / "params.csv").open() as f:
        out["rows"] = list(csv.DictReader(f))
    out["acks"] = [decode_ack(r) for r in out["frames"] if r.ok and r.name == "PARAM_ACK"]
    return out


def setp(name: str, value: float, now_s: float, key: bytes = KEY) -> Callable[[str], None]:
    """A scripted `rac ctl set`: a new signed session (its FV from ``now_s``)."""
    def send(channel: str) -> None:
        signer = ParamSigner(key, now_s=now_s)
        with can.Bus(interface="virtual", channel=channel, ignore_config=True) as bus:
            bus.send(signer.sync())
            bus.send(signer.set(NAMES.index(name), value))
    return send


def arm(channel: str) -> None:
    with can.Bus(interface="virtual", channel=channel, ignore_config=True) as bus:
        ctl.send_request(bus, Codec.load(), OperatorRequest.ARM, 0.0, sleep=lambda s: None)


def test_gain_in_bounds_ramps_in_out_of_bounds_and_wrong_state_refused(tmp_path, monkeypatch):
    t0 = 1.75e9  # mid-2025: before the wall clock `rac ctl set` takes its FV from
    out = _run(tmp_path, monkeypatch, 1.0, {
        20: setp("gain.k1", 150.0, t0),  # READY: kept, applied when RUNNING starts
        50: arm,
        200: setp("gain.k1", 250.0, t0 + 1),  # outside [50, 200]
        300: setp("gain.k1", 180.0, t0 + 2),  # RUNNING: ramped over 0.5 s
        900: setp("gain.k1", 100.0, t0 + 3, key=b"x" * 32),  # wrong key
    })
    node, rows = out["node"], out["rows"]
    assert [(int(r["tick"]), r["state"], r["name"], float(r["requested"]), r["result"],
             float(r["value"])) for r in rows] == [
        (20, "READY", "gain.k1", 150.0, "ACCEPTED", 150.0),
        (200, "RUNNING", "gain.k1", 250.0, "OUT_OF_BOUNDS", 150.0),
        (300, "RUNNING", "gain.k1", 180.0, "ACCEPTED", 180.0),
        (900, "RUNNING", "gain.k1", 100.0, "AUTH_ERROR", 180.0),
    ]
    assert [(i, res) for i, res, _ in out["acks"]] == [
        (NAMES.index("gain.k1"), r) for r in (ParamResult.ACCEPTED, ParamResult.OUT_OF_BOUNDS,
                                              ParamResult.ACCEPTED, ParamResult.AUTH_ERROR)]
    assert node.step.controller.gains.k1 == 180.0  # the ramp reached its end
    assert node.sup.e2e_errors == 0  # new sessions' counters are not E2E errors
    assert any("param gain.k1 = 250: OUT_OF_BOUNDS" in e for e in out["events"])


def test_replayed_session_and_stopped_state_refused(tmp_path, monkeypatch):
    t0 = 1.75e9  # mid-2025: before the wall clock `rac ctl set` takes its FV from
    out = _run(tmp_path, monkeypatch, 0.5, {
        50: arm,
        100: setp("ref.offset", 0.002, t0),
        200: setp("ref.offset", 0.001, t0),  # the same FV again: the sync is refused
        300: lambda ch: main(["ctl", "stop", "--interface", "virtual", "--channel", ch,
                              "--no-wait"]),
        400: lambda ch: main(["ctl", "set", "ref.offset=0", "--interface", "virtual",
                              "--channel", ch, "--no-wait"]),
    })
    rows = out["rows"]
    assert [(r["state"], r["result"]) for r in rows] == [
        ("RUNNING", "ACCEPTED"), ("RUNNING", "AUTH_ERROR"), ("SAFE", "WRONG_STATE")]
    assert out["node"].sup.state is ControllerState.SAFE
    # the offset came in as a C^3 ramp over 1 s: y_d's curvature stays that of the sine
    # (a*dt^2 ~ 1e-6 m); a step of even 0.1 mm would show as 1e-4 here
    yd = out["log"]["y_d"]
    assert np.max(np.abs(np.diff(yd[100:300], 2))) < 2e-6
    assert out["node"].live.values["ref.offset"] == 0.002


def test_each_decision_is_on_disk_at_once_not_only_at_the_end(tmp_path, monkeypatch):
    """params.csv holds a decision from its tick on (a run killed later keeps it)."""
    t0 = 1.75e9
    seen: list[list[dict]] = []

    def look(channel: str) -> None:
        path = tmp_path / "run" / "params.csv"
        with path.open() as f:
            seen.append(list(csv.DictReader(f)))

    _run(tmp_path, monkeypatch, 0.4, {
        20: setp("gain.k1", 150.0, t0), 50: arm, 100: look,
        200: setp("gain.k1", 250.0, t0 + 1), 300: look})
    assert [[(int(r["tick"]), r["result"]) for r in rows] for rows in seen] == [
        [(20, "ACCEPTED")], [(20, "ACCEPTED"), (200, "OUT_OF_BOUNDS")]]
    assert not (tmp_path / "run" / ".params.csv.tmp").exists()
