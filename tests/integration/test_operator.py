"""The operator path end to end: OPERATOR_CMD frames (scripted, and from `rac ctl`) to the real
loop and the simulator, in one process and virtual time on the `virtual` bus (deterministic).

Arm -> RUNNING; a fault -> FAULT, latched (an ARM is refused); RESET -> INIT -> READY; ARM ->
RUNNING again, its reference from the measured position; STOP -> SAFE with the safe command.
The loop runs on to its duration through all of it and logs every tick.
"""

from __future__ import annotations

import uuid
from collections.abc import Callable

import can
import numpy as np
import pytest

from bench.cli import ctl
from bench.cli.main import main
from bench.cli.run import EXIT_OK, exit_code
from canbus.factory import open_bus
from dbc.codec import Codec
from dbc.enums import ControllerState, FaultCode, OperatorRequest
from tests.support.operator_loop import run_operator_loop

S, F, R = ControllerState, FaultCode, OperatorRequest


def operator(request: OperatorRequest) -> Callable[[str], None]:
    """A scripted `rac ctl`: a new session (fresh codec and counter) sending one request."""
    def send(channel: str) -> None:
        with can.Bus(interface="virtual", channel=channel, ignore_config=True) as bus:
            ctl.send_request(bus, Codec.load(), request, 0.0, sleep=lambda s: None)
    return send


def rac_ctl(request: str) -> Callable[[str], None]:
    """The real command line, sending on the run's virtual channel."""
    def send(channel: str) -> None:
        assert main(["ctl", request, "--interface", "virtual", "--channel", channel,
                     "--no-wait"]) == 0
    return send


def _spans(log, state: ControllerState) -> list[tuple[int, int]]:
    """[start, end) tick ranges of ``state`` in the log."""
    on = np.r_[False, log["state"] == float(state), False]
    edges = np.flatnonzero(np.diff(on.astype(int)))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))


def test_arm_fault_reset_arm_stop(tmp_path, monkeypatch) -> None:
    spike_at = 0.3  # [s] simulated time: one position sample beyond the soft limit
    out = run_operator_loop(tmp_path, monkeypatch, 1.2, {
        100: operator(R.ARM), 500: operator(R.ARM), 550: operator(R.RESET),
        650: operator(R.ARM), 900: operator(R.STOP),
    }, faults=(f"spike:sensor=position,offset=0.16,at={spike_at}",))
    node, log, cmds = out["node"], out["log"], out["cmds"]
    sup = node.sup
    k_fault = round(spike_at / node.dt) - out["offset"]
    assert [(tr.tick, tr.to, tr.fault) for tr in sup.transitions] == [
        (0, S.READY, F.NONE),  # operator mode: no arming by itself
        (100, S.ARMED, F.NONE), (100, S.RUNNING, F.NONE),
        (k_fault, S.FAULT, F.POSITION_LIMIT),  # latched: the ARM at 500 is refused
        (550, S.INIT, F.NONE), (551, S.READY, F.NONE),
        (650, S.ARMED, F.NONE), (650, S.RUNNING, F.NONE),
        (900, S.STOPPING, F.OPERATOR_STOP), (900, S.SAFE, F.OPERATOR_STOP),
    ]
    assert [(w.tick, w.message) for w in sup.warnings] == [
        (500, "operator ARM ignored in FAULT: RESET first")]
    # the loop ran its whole duration; enable and the computed command only while RUNNING
    assert out["result"].ticks == 1200 == len(log) and len(cmds) == 1201
    assert _spans(log, S.RUNNING) == [(100, k_fault), (650, 900)]
    running = np.zeros(1201, dtype=bool)
    running[100:k_fault] = running[650:900] = True
    assert all(r.ok for r in cmds)
    assert [bool(r.signals["enable"]) for r in cmds] == running.tolist()
    assert all(r.signals["command"] == 0.0 for r, on in zip(cmds, running, strict=True)
               if not on)
    assert set(log["u"][~running[:1200]]) == {0.0}
    # the second run starts its reference at the measured position and tracks it
    e = log["y"] - log["y_d"]
    assert abs(e[650]) < 5e-6 and np.max(np.abs(e[650:900])) < 200e-6
    # CTRL_STATUS followed every state, the last one SAFE / OPERATOR_STOP
    seen = [r.signals["state"] for r in out["status"]]
    changes = [s for i, s in enumerate(seen) if i == 0 or s != seen[i - 1]]
    assert changes == [S.READY, S.RUNNING, S.FAULT, S.INIT, S.READY, S.RUNNING, S.SAFE]
    assert out["status"][-1].signals["fault_code"] == F.OPERATOR_STOP
    assert sup.e2e_errors == 0  # new operator sessions resynchronise, no E2E errors
    assert exit_code(node) == EXIT_OK
    assert any("RUNNING -> FAULT [POSITION_LIMIT]" in e for e in out["events"])
    assert any("WARNING operator ARM ignored" in e for e in out["events"])


def test_without_an_arm_the_run_stays_ready_and_ends_safe(tmp_path, monkeypatch) -> None:
    out = run_operator_loop(tmp_path, monkeypatch, 0.3, {})
    node, log = out["node"], out["log"]
    assert [tr.to for tr in node.sup.transitions] == [S.READY, S.STOPPING, S.SAFE]
    assert set(log["state"]) == {float(S.READY)} and set(log["u"]) == {0.0}
    assert not any(r.signals["enable"] for r in out["cmds"])
    assert exit_code(node) == EXIT_OK


def test_rac_ctl_over_the_virtual_bus_drives_the_loop(tmp_path, monkeypatch, capsys) -> None:
    out = run_operator_loop(tmp_path, monkeypatch, 0.4, {
        50: rac_ctl("arm"), 150: rac_ctl("stop"), 200: rac_ctl("reset"), 250: rac_ctl("arm"),
    })
    sup = out["node"].sup
    assert [(tr.tick, tr.to) for tr in sup.transitions] == [
        (0, S.READY), (50, S.ARMED), (50, S.RUNNING), (150, S.STOPPING), (150, S.SAFE),
        (200, S.INIT), (201, S.READY), (250, S.ARMED), (250, S.RUNNING),
        (399, S.STOPPING), (399, S.SAFE)]
    assert sup.fault is F.NONE and sup.warnings == [] and sup.e2e_errors == 0
    assert _spans(out["log"], S.RUNNING) == [(50, 150), (250, 400)]  # stop after the last
    printed = capsys.readouterr().out.splitlines()
    assert [line.split(" (")[0] for line in printed] == [
        "rac ctl: ARM sent", "rac ctl: STOP sent", "rac ctl: RESET sent", "rac ctl: ARM sent"]
    assert "5 OPERATOR_CMD frames on virtual test-op-" in printed[0]


# -- rac ctl waiting for CTRL_STATUS -------------------------------------------------------


class Answering(can.BusABC):
    """The bus `rac ctl` opens, with a stand-in controller behind it: each valid request it
    sends is answered at once by a CTRL_STATUS from another handle on the channel."""

    def __init__(self, inner: can.BusABC, channel: str,
                 answers: dict[OperatorRequest, tuple[int, int]]) -> None:
        self.inner, self.answers = inner, answers
        self.peer = can.Bus(interface="virtual", channel=channel, ignore_config=True)
        self.rx, self.codec = Codec.load().receiver(), Codec.load()
        self.seen: list[OperatorRequest] = []
        super().__init__(channel=None)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.inner.send(msg, timeout)
        r = self.rx.decode(msg)
        if r.ok and r.name == "OPERATOR_CMD":
            req = OperatorRequest(r.signals["request"])
            self.seen.append(req)
            if req in self.answers:
                state, fault = self.answers[req]
                self.peer.send(self.codec.encode("CTRL_STATUS", {
                    "state": state, "fault_code": fault, "overrun_count": 0,
                    "rx_error_count": 0}))

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.inner.recv(timeout), False

    def shutdown(self) -> None:
        self.peer.shutdown()
        self.inner.shutdown()
        super().shutdown()


@pytest.fixture
def answering(monkeypatch):
    """`rac ctl`'s bus answered by a stand-in controller; yields the answers to fill in."""
    answers: dict[OperatorRequest, tuple[int, int]] = {}
    opened: list[Answering] = []

    def fake_open_bus(settings):
        bus = Answering(open_bus(settings), settings["channel"], answers)
        opened.append(bus)
        return bus

    monkeypatch.setattr(ctl, "open_bus", fake_open_bus)
    yield answers, opened


def _ctl(*args: str) -> int:
    return main(["ctl", *args, "--interface", "virtual",
                 "--channel", f"test-ctl-{uuid.uuid4().hex[:8]}"])


def test_rac_ctl_waits_for_the_state_its_request_leads_to(answering, capsys) -> None:
    answers, opened = answering
    answers[R.STOP] = (S.SAFE, F.OPERATOR_STOP)
    assert _ctl("stop", "--timeout", "5") == ctl.EXIT_OK
    assert opened[0].seen == [R.NONE, R.NONE, R.STOP, R.STOP, R.STOP]
    assert capsys.readouterr().out.splitlines()[-1] == "controller: SAFE [OPERATOR_STOP]"


def test_rac_ctl_says_when_the_controller_did_not_follow(answering, capsys) -> None:
    answers, _ = answering
    answers[R.ARM] = (S.FAULT, F.SUPPLY_LOW)  # e.g. a latched fault: ARM refused
    assert _ctl("arm", "--timeout", "0.2") == ctl.EXIT_NOT_REACHED
    assert capsys.readouterr().out.splitlines()[-1] == (
        "rac ctl: controller FAULT [SUPPLY_LOW], not RUNNING, after 0.2 s (its stderr says why)")


def test_rac_ctl_without_a_controller_on_the_bus(answering, capsys) -> None:
    assert _ctl("reset", "--timeout", "0.1") == ctl.EXIT_NOT_REACHED
    assert "no CTRL_STATUS within 0.1 s" in capsys.readouterr().out
