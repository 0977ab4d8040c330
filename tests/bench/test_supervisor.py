"""The supervisor: each detection reaches its documented state within its bound (docs/safety.md).

The tests feed the state machine ticks directly; the loop's own tests are in test_loop.py.
"""

from __future__ import annotations

import math
from typing import Any

import can
import pytest

from bench.config import load_config
from bench.feedback import Feedback
from bench.supervisor import Supervisor, SupervisorConfig
from dbc.enums import ControllerState, FaultCode, OperatorRequest, Status

S, F, R = ControllerState, FaultCode, OperatorRequest
CFG = SupervisorConfig()
SAFE_U = -0.25  # a non-zero safe command, to tell it from a computed one
Y, P1, P2, PS = 0.0, 35e5, 35e5, 70e5


def fb(new_pos: bool = True, new_pres: bool = True, y: float = Y, p1: float = P1,
       p2: float = P2, ps: float = PS) -> Feedback:
    """The loop's feedback at a tick: plausible values, both frames new, unless told."""
    return Feedback(y, p1, p2, ps, new_pos=new_pos, new_pres=new_pres)


def running(cfg: SupervisorConfig = CFG) -> Supervisor:
    sup = Supervisor(cfg, SAFE_U)
    assert sup.tick(0, 0.0, fb(True, True))
    assert sup.state is S.RUNNING
    return sup


def feed(sup: Supervisor, k0: int, n: int, **kw: Any) -> list[bool]:
    """n ticks from k0 with fresh, plausible feedback unless kw overrides it."""
    args = {"new_pos": True, "new_pres": True, "y": Y, "p1": P1, "p2": P2, "ps": PS,
            "overruns": 0} | kw
    overruns = args.pop("overruns")
    return [sup.tick(k, k * 1e-3, Feedback(**args), overruns) for k in range(k0, k0 + n)]


def test_start_walks_init_ready_armed_running_in_one_tick_when_auto_armed() -> None:
    sup = Supervisor(CFG, SAFE_U)
    assert not sup.tick(0, 0.0, fb(False, False, math.nan, math.nan, math.nan, math.nan))
    assert sup.state is S.INIT and sup.transitions == []
    assert not sup.tick(1, 1e-3, fb(True, False, Y, math.nan, math.nan, math.nan))  # no PRES_FB yet
    assert sup.tick(2, 2e-3, fb(False, True))
    assert [(tr.frm, tr.to) for tr in sup.transitions] == [
        (S.INIT, S.READY), (S.READY, S.ARMED), (S.ARMED, S.RUNNING)]
    assert all(tr.tick == 2 and tr.fault is F.NONE for tr in sup.transitions)
    assert sup.command(3, 3e-3, 1.5, 0.0) == 1.5


def test_without_auto_arm_the_operator_arms() -> None:
    sup = Supervisor(SupervisorConfig(auto_arm=False), SAFE_U)
    assert feed(sup, 0, 3) == [False] * 3 and sup.state is S.READY
    assert sup.command(3, 3e-3, 1.5, 0.0) == SAFE_U  # not RUNNING: the safe command
    assert sup.arm(3, 3e-3) and sup.state is S.ARMED
    assert feed(sup, 4, 1) == [True] and sup.state is S.RUNNING
    assert not sup.arm(5, 5e-3)


def test_stale_feedback_gives_safe_within_stale_ticks_and_is_not_latched() -> None:
    sup = running()
    n = CFG.stale_ticks
    ok = feed(sup, 1, n, new_pos=False)  # POS_FB stops after tick 0
    assert ok == [True] * (n - 1) + [False]  # SAFE on the n-th tick without a new frame
    assert sup.state is S.SAFE and sup.fault is F.RX_TIMEOUT and "POS_FB" in sup.message
    tr = sup.transitions[-1]
    assert (tr.tick, tr.frm, tr.to, tr.fault) == (n, S.RUNNING, S.SAFE, F.RX_TIMEOUT)
    assert sup.command(n + 1, 0.0, 2.0, 0.0) == SAFE_U
    assert feed(sup, n + 1, 5) == [False] * 5 and sup.state is S.SAFE  # stays stopped
    assert sup.rearm(n + 6, 0.0) and sup.state is S.READY  # a SAFE needs no reset()


def test_stale_pressure_feedback_too() -> None:
    sup = running()
    feed(sup, 1, CFG.stale_ticks, new_pres=False)
    assert sup.state is S.SAFE and "PRES_FB" in sup.message


@pytest.mark.parametrize(("status", "name"), [(Status.CRC_ERROR, "POS_FB"),
                                              (Status.COUNTER_REPEAT, "PRES_FB"),
                                              (Status.COUNTER_JUMP, "POS_FB"),
                                              (Status.WRONG_LENGTH, "PRES_FB")])
def test_an_e2e_burst_latches_fault_at_the_next_tick(status: Status, name: str) -> None:
    sup = running()
    for i in range(CFG.e2e_burst - 1):  # one fewer than the burst: still running
        sup.frame_error(status, name, 1 + i)
    assert feed(sup, 1, 1) == [True]
    sup.frame_error(status, name, 2)
    assert feed(sup, 2, 1) == [False]
    assert sup.state is S.FAULT and sup.fault is F.E2E_ERROR and status.name in sup.message


def test_e2e_errors_spread_beyond_the_window_do_not_trip() -> None:
    sup = running()
    w = CFG.e2e_window_ticks // (CFG.e2e_burst - 1) + 1  # burst n spans (n-1)*w >= window
    for i in range(3 * CFG.e2e_burst):
        sup.frame_error(Status.CRC_ERROR, "POS_FB", i * w)
        feed(sup, i * w, 1)
    assert sup.state is S.RUNNING and sup.e2e_errors == 3 * CFG.e2e_burst


def test_unknown_ids_are_not_e2e_errors() -> None:
    sup = running()
    for k in range(50):
        sup.frame_error(Status.UNKNOWN_ID, "", k)
    assert feed(sup, 1, 1) == [True]


@pytest.mark.parametrize(("status", "code"), [(Status.OUT_OF_RANGE, F.SENSOR_FAULT),
                                              (Status.NOT_FINITE, F.NOT_FINITE)])
def test_a_feedback_value_out_of_range_or_not_finite_latches_fault(status, code) -> None:
    sup = running()
    sup.frame_error(status, "PRES_FB", 1)
    assert feed(sup, 1, 1) == [False] and sup.state is S.FAULT and sup.fault is code


def test_a_sensor_reporting_a_bad_status_latches_fault() -> None:
    sup = running()
    sup.sensor_status("POS_FB", 3)
    assert feed(sup, 1, 1) == [False] and sup.fault is F.SENSOR_FAULT


@pytest.mark.parametrize(("kw", "code"), [
    ({"y": 0.1501}, F.POSITION_LIMIT), ({"y": -0.16}, F.POSITION_LIMIT),
    ({"y": math.nan}, F.NOT_FINITE), ({"p1": 260e5}, F.PRESSURE_LIMIT),
    ({"p2": -1e5}, F.PRESSURE_LIMIT), ({"ps": math.inf}, F.PRESSURE_LIMIT),
    ({"ps": math.nan}, F.NOT_FINITE),
])
def test_values_beyond_the_limits_latch_fault_on_the_same_tick(kw: dict, code: FaultCode) -> None:
    sup = running()
    assert feed(sup, 1, 1, **kw) == [False]
    assert sup.state is S.FAULT and sup.fault is code and sup.transitions[-1].tick == 1


def test_a_non_finite_controller_output_gives_the_safe_command_and_fault() -> None:
    sup = running()
    assert sup.command(1, 1e-3, math.nan, 0.0) == SAFE_U
    assert sup.state is S.FAULT and sup.fault is F.NOT_FINITE


def test_tracking_error_beyond_the_limit_for_tracking_ticks_latches_fault() -> None:
    sup = running()
    e = 1.5 * CFG.tracking_limit
    out = [sup.command(k, 0.0, 1.0, e) for k in range(1, CFG.tracking_ticks + 1)]
    assert out == [1.0] * (CFG.tracking_ticks - 1) + [SAFE_U]
    assert sup.state is S.FAULT and sup.fault is F.TRACKING_ERROR and "tracking" in sup.message


def test_a_tracking_error_that_comes_and_goes_does_not_trip() -> None:
    sup = running()
    for k in range(100):
        sup.command(k, 0.0, 1.0, 0.02 if k % CFG.tracking_ticks else 0.0)
    assert sup.state is S.RUNNING


def test_an_overrun_burst_latches_fault() -> None:
    sup = running()
    feed(sup, 1, 1, overruns=CFG.overrun_burst - 1)
    assert sup.state is S.RUNNING
    feed(sup, 2, 1, overruns=CFG.overrun_burst)
    assert sup.state is S.FAULT and sup.fault is F.OVERRUN


def test_overruns_spread_out_do_not_trip() -> None:
    sup = running()
    for i in range(1, 100):
        feed(sup, i * CFG.overrun_window_ticks // 4, 1, overruns=i)
    assert sup.state is S.RUNNING


def test_a_bus_error_latches_fault_at_the_next_tick() -> None:
    sup = running()
    sup.bus_error("send", can.CanOperationError("Transmit buffer full"))
    assert feed(sup, 1, 1) == [False]
    assert sup.fault is F.INTERNAL and "Transmit buffer full" in sup.message


def test_fault_latches_until_reset_and_is_not_overwritten() -> None:
    sup = running()
    feed(sup, 1, 1, y=0.2)
    first = sup.message
    feed(sup, 2, 50)  # feedback good again
    sup.frame_error(Status.NOT_FINITE, "POS_FB", 60)
    feed(sup, 60, 1, new_pos=False)
    sup.stop(61, 0.061, F.OPERATOR_STOP, "SIGTERM")
    assert sup.state is S.FAULT and sup.message == first and not sup.rearm(62, 0.0)
    assert sup.command(62, 0.0, 3.0, 0.0) == SAFE_U
    assert sup.reset(63, 0.063) and sup.state is S.INIT and sup.fault is F.NONE
    assert feed(sup, 64, 1) == [False] and sup.state is S.READY  # auto_arm arms only once
    assert sup.arm(65, 0.065) and feed(sup, 65, 1) == [True]  # a fresh start takes an ARM
    tos = [tr.to for tr in sup.transitions]
    assert tos == [S.READY, S.ARMED, S.RUNNING, S.FAULT, S.INIT, S.READY, S.ARMED, S.RUNNING]


def test_stop_then_stopped_ends_in_safe() -> None:
    sup = running()
    sup.stop(5, 5e-3, F.OPERATOR_STOP, "stopped by SIGTERM")
    assert sup.state is S.STOPPING and sup.command(5, 0.0, 1.0, 0.0) == SAFE_U
    sup.stopped(5, 5e-3)
    assert sup.state is S.SAFE and sup.fault is F.OPERATOR_STOP
    assert str(sup.transitions[-1]).endswith("STOPPING -> SAFE [OPERATOR_STOP] stopped by SIGTERM")


def test_estimates_at_a_projection_bound_for_long_give_one_warning_not_a_fault() -> None:
    box = (("th1", 0, 1.0, 3.0), ("th2", 1, 1.0, 3.0), ("th3", 2, 1.0, 3.0))
    sup = Supervisor(CFG, SAFE_U, estimate_bounds=box)
    feed(sup, 0, 1)
    for k in range(CFG.bound_warn_ticks + 10):
        sup.command(k, 0.0, 1.0, 0.0, (2.0, 3.0, 2.0))  # theta2 at its upper bound
    assert sup.state is S.RUNNING and len(sup.warnings) == 1
    assert sup.warnings[0].tick == CFG.bound_warn_ticks - 1
    assert "th2 3" in sup.warnings[0].message
    sup.command(0, 0.0, 1.0, 0.0, (2.0, 2.0, 2.0))
    assert len(sup.warnings) == 1


def test_an_estimate_at_a_zero_or_negative_bound_is_seen_too() -> None:
    """The ARC's boxes: the block scale from 0, the lumped disturbance symmetric about 0."""
    box = (("block_h", 0, 0.0, 5.0), ("d_h", 1, -2e-5, 2e-5))
    sup = Supervisor(CFG, SAFE_U, estimate_bounds=box)
    feed(sup, 0, 1)
    for k in range(CFG.bound_warn_ticks):
        sup.command(k, 0.0, 1.0, 0.0, (1.0, -2e-5))
    assert len(sup.warnings) == 1 and "d_h" in sup.warnings[0].message


# -- operator requests (OPERATOR_CMD) -------------------------------------------------------


def test_operator_mode_waits_in_ready_for_an_arm() -> None:
    sup = Supervisor(SupervisorConfig(auto_arm=False), SAFE_U)
    assert feed(sup, 0, 50) == [False] * 50 and sup.state is S.READY
    sup.operator(R.ARM)
    assert sup.state is S.READY  # acted on at the next tick, not between ticks
    assert feed(sup, 50, 1) == [True] and sup.state is S.RUNNING
    assert [(tr.tick, tr.to, tr.message) for tr in sup.transitions[-2:]] == [
        (50, S.ARMED, "armed by the operator"), (50, S.RUNNING, "running")]
    assert sup.runs == 1


def test_a_request_acts_once_until_another_comes() -> None:
    sup = running()
    for _ in range(5):  # a held STOP: one stop
        sup.operator(R.STOP)
    feed(sup, 1, 1)
    sup.stopped(1, 1e-3)
    for _ in range(3):
        sup.operator(R.STOP)  # the same request again: nothing new, no warning either
    feed(sup, 2, 1)
    assert sup.state is S.SAFE and sup.warnings == []
    sup.operator(R.NONE)
    sup.operator(R.STOP)  # after a NONE it is a new request: already SAFE, a warning
    feed(sup, 3, 1)
    assert len(sup.warnings) == 1 and "already SAFE" in sup.warnings[0].message


def test_operator_stop_goes_to_safe_with_the_safe_command() -> None:
    sup = running()
    sup.operator(R.STOP)
    assert feed(sup, 1, 1) == [False] and sup.state is S.STOPPING
    assert sup.command(1, 1e-3, 2.0, 0.0) == SAFE_U
    sup.stopped(1, 1e-3)
    assert sup.state is S.SAFE and sup.fault is F.OPERATOR_STOP
    assert sup.message == "stopped by the operator"
    sup.operator(R.ARM)  # SAFE needs a RESET before an ARM
    assert feed(sup, 2, 1) == [False] and sup.state is S.SAFE
    assert "RESET first" in sup.warnings[-1].message


def test_reset_leaves_fault_and_running_again_needs_a_new_arm() -> None:
    sup = running()  # auto_arm: it armed itself once
    feed(sup, 1, 1, y=0.2)
    assert sup.state is S.FAULT
    sup.operator(R.ARM)
    feed(sup, 2, 1)
    assert sup.state is S.FAULT and "RESET first" in sup.warnings[-1].message
    sup.operator(R.RESET)
    assert feed(sup, 3, 1) == [False] and sup.state is S.INIT and sup.fault is F.NONE
    assert feed(sup, 4, 20) == [False] * 20 and sup.state is S.READY  # no second auto-arm
    sup.operator(R.ARM)
    assert feed(sup, 24, 1) == [True] and sup.runs == 2
    assert [tr.to for tr in sup.transitions][3:] == [S.FAULT, S.INIT, S.READY, S.ARMED,
                                                     S.RUNNING]


def test_requests_that_do_not_apply_are_warnings_and_change_nothing() -> None:
    sup = running()
    for req in (R.ARM, R.RESET):
        sup.operator(req)
        assert feed(sup, 1, 1) == [True] and sup.state is S.RUNNING
    assert [w.message for w in sup.warnings] == [
        "operator ARM ignored in RUNNING: already armed",
        "operator RESET ignored in RUNNING: nothing to reset"]


def test_requests_of_one_tick_apply_in_their_order() -> None:
    sup = running()
    sup.operator(R.STOP)
    sup.operator(R.ARM)  # both drained before the same tick: STOP first, then ARM is refused
    assert feed(sup, 1, 1) == [False] and sup.state is S.STOPPING
    assert "ARM ignored in STOPPING" in sup.warnings[-1].message


# -- plausibility: frozen position, supply, gaps -----------------------------------------------


def test_a_position_frozen_under_a_driven_valve_latches_sensor_fault() -> None:
    sup = running()  # sample of tick 0 is Y
    n = CFG.freeze_ticks + CFG.freeze_lag_ticks
    ok = []
    for k in range(1, n + 1):
        ok.append(sup.tick(k, k * 1e-3, fb(True, True)))
        if ok[-1]:
            sup.command(k, k * 1e-3, 2.0, 0.0)
    assert ok == [True] * (n - 1) + [False]  # on the (freeze + lag)-th repeated sample
    assert sup.state is S.FAULT and sup.fault is F.SENSOR_FAULT and "frozen" in sup.message


def test_commands_too_recent_to_have_moved_the_piston_do_not_count() -> None:
    sup = running()
    lag = CFG.freeze_lag_ticks
    first_big = 3 * CFG.freeze_ticks
    trip = None
    for k in range(1, first_big + 50):
        if not sup.tick(k, k * 1e-3, fb(True, True)):
            trip = k
            break
        sup.command(k, k * 1e-3, 0.0 if k < first_big else 10.0, 0.0)
    # one 10 V command averages 1 V over freeze_ticks: it counts once older than the lag
    assert trip == first_big + lag + 1 and sup.fault is F.SENSOR_FAULT


@pytest.mark.parametrize("moving", [False, True])
def test_a_still_position_under_a_small_command_or_a_moving_one_never_trips(moving) -> None:
    sup = running()
    for k in range(1, 3000):
        y = Y + 1e-6 * (k % 2) if moving else Y
        assert sup.tick(k, k * 1e-3, fb(True, True, y))
        sup.command(k, k * 1e-3, 5.0 if moving else 0.9 * CFG.freeze_u_min, 0.0)
    assert sup.state is S.RUNNING


def test_low_supply_while_running_latches_supply_low_after_supply_ticks() -> None:
    sup = running()
    n = CFG.supply_ticks
    assert feed(sup, 1, n - 1, ps=20e5) == [True] * (n - 1)  # a dip shorter than the bound
    assert feed(sup, n, 5) == [True] * 5
    assert feed(sup, n + 5, n, ps=20e5) == [True] * (n - 1) + [False]
    assert sup.state is S.FAULT and sup.fault is F.SUPPLY_LOW and "20.0 bar" in sup.message
    assert sup.transitions[-1].tick == 2 * n + 4


def test_low_supply_before_arming_is_not_ready_not_a_fault() -> None:
    sup = Supervisor(CFG, SAFE_U)  # auto_arm: it arms once the supply is up
    assert feed(sup, 0, 100, ps=0.0) == [False] * 100 and sup.state is S.INIT
    assert feed(sup, 100, 1) == [True] and sup.state is S.RUNNING
    sup = Supervisor(SupervisorConfig(auto_arm=False), SAFE_U)
    feed(sup, 0, 5)
    assert sup.state is S.READY
    feed(sup, 5, CFG.supply_ticks, ps=10e5)
    assert sup.state is S.INIT and sup.fault is F.NONE and "not ready" in sup.message
    sup.operator(R.ARM)
    assert feed(sup, 100, 1, ps=10e5) == [False] and sup.state is S.INIT
    assert "ignored in INIT" in sup.warnings[-1].message


def test_gaps_in_the_feedback_burst_to_rx_jitter() -> None:
    sup = running()
    trip = None
    for k in range(1, 1000):  # every other tick without a new sample
        if not sup.tick(k, k * 1e-3, fb(k % 2 == 0, True)):
            trip = k
            break
    assert trip == 2 * CFG.rx_miss_burst - 1  # the 50th miss, 99 ticks in (window 200)
    assert sup.state is S.FAULT and sup.fault is F.RX_JITTER


def test_gaps_before_arming_are_not_jitter() -> None:
    sup = Supervisor(SupervisorConfig(auto_arm=False))
    for k in range(1000):  # READY, waiting for an operator ARM, every other tick a gap
        sup.tick(k, k * 1e-3, fb(k % 2 == 0, True))
    assert sup.state is S.READY and sup.fault is F.NONE
    sup.operator(R.ARM)
    trip = None
    for k in range(1000, 2000):  # the same gaps once it runs: RX_JITTER
        ok = sup.tick(k, k * 1e-3, fb(k % 2 == 0, True, Y + 1e-6 * k))
        if not ok and sup.state is S.FAULT:
            trip = k
            break
    assert trip is not None and sup.fault is F.RX_JITTER


def test_sparse_gaps_and_one_long_gap_are_not_jitter() -> None:
    sup = running()
    for k in range(1, 5000):  # one tick in five without a new sample: 20 % < 25 %
        assert sup.tick(k, k * 1e-3, fb(k % 5 != 0, True))
    feed(sup, 5000, 60, new_pos=False)  # a long gap is stale feedback, counted once as such
    assert sup.state is S.SAFE and sup.fault is F.RX_TIMEOUT


def test_config_is_validated_and_loaded_from_toml(tmp_path) -> None:
    with pytest.raises(ValueError):
        SupervisorConfig(stale_ticks=0)
    with pytest.raises(ValueError):
        SupervisorConfig(pressure_min=1.0, pressure_max=0.0)
    for bad in ({"freeze_u_min": 0.0}, {"freeze_lag_ticks": -1}, {"rx_miss_burst": 0},
                {"supply_ticks": 0}, {"supply_min": 300e5}):
        with pytest.raises(ValueError):
            SupervisorConfig(**bad)
    assert load_config().supervisor == SupervisorConfig()
    f = tmp_path / "c.toml"
    f.write_text("[supervisor]\nstale_ticks = 4\n")
    assert load_config(f).supervisor.stale_ticks == 4


# -- the loop on the virtual bus, in virtual time ---------------------------------------------
