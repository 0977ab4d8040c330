"""ControlStep keeps time: skipped ticks and repeated samples (docs/tuning.md, "Skipped ticks")."""

from __future__ import annotations

import pytest

from bench.config import load_config
from bench.control_step import MAX_STEP_TICKS, ControlStep

CFG = load_config()
DT = CFG.loop.dt
V = 0.02  # a steady 20 mm/s ramp [m/s]
DP = 400.0 * V / CFG.cylinder.area  # p1 - p2 that holds V against the damping b = 400 N*s/m
P = (35e5 + DP / 2, 35e5 - DP / 2, 70e5, 1e5)


def _follow(ticks: list[int], controller: str = "pid", repeats: frozenset[int] = frozenset()
            ) -> ControlStep:
    """A control step that followed y = V*t at ``ticks`` (no call in between: skipped);
    at the ticks in ``repeats`` it is given the previous sample again."""
    step = ControlStep(CFG, controller, "control", 0.0)
    ym = 0.0
    for k in ticks:
        if k not in repeats:
            ym = V * k * DT
        step(k * DT, ym, P, repeat=k in repeats)
    return step


def test_skipped_ticks_are_one_longer_step_for_the_estimator() -> None:
    every = list(range(300))
    with_gaps = [k for k in every if k < 200 or k % 5 == 0]  # 4 of 5 ticks skipped at the end
    assert _follow(every).record.v == pytest.approx(V, rel=0.02)
    # stepped by one tick per call, the estimator saw this ramp five times faster (0.1 m/s)
    assert _follow(with_gaps).record.v == pytest.approx(V, rel=0.02)


def test_the_step_is_capped() -> None:
    step = ControlStep(CFG, "pid", "control", 0.0)
    seen = []
    for k in (0, 1, 4, 104):
        step(k * DT, 0.0, P)
        seen.append(step.estimator._dt)  # the step its last update was made with
    assert seen == pytest.approx([DT, DT, 3 * DT, MAX_STEP_TICKS * DT])


def test_a_repeated_sample_is_predicted_over_and_keeps_the_velocity() -> None:
    ticks = list(range(300))
    fresh = _follow(ticks)
    stalled = _follow(ticks, repeats=frozenset({150, 299}))
    assert stalled.record.v == pytest.approx(V, rel=0.02)  # measured again, v_hat fell to ~0.01
    assert stalled.record.y == pytest.approx(fresh.record.y, abs=0.1e-6)  # y_hat predicted to t


def test_integral_steps_over_the_skipped_time() -> None:
    """The law's int(e_y) (eq. 11) integrates over the time that passed, not per call."""
    ticks = [0, 1, 2, 6]
    step = ControlStep(CFG, "rac", "control", 0.0)
    before = 0.0
    for k in ticks:
        before = step.controller.int_e
        step(k * DT, 1e-5, P)
    e_y = step.record.y - step.record.y_d
    assert step.controller.int_e - before == pytest.approx(e_y * 4 * DT, rel=1e-9)


@pytest.mark.parametrize("event", ["skip", "repeat"])
def test_adaptation_holds_after_a_command_that_never_went_out(event: str) -> None:
    step = ControlStep(CFG, "rac", "control", 0.0)
    hold_s = step.hold_after_late_s
    held = []
    k_event = 100
    ticks = [k for k in range(160) if event != "skip" or k != k_event - 1]
    for k in ticks:
        step(k * DT, 0.0, P, repeat=event == "repeat" and k == k_event)
        held.append((k, step.controller.hold_adaptation))
    holding = {k for k, h in held if h}
    n = round(hold_s / DT)  # 20 ticks; the 21st too where t rounds below the hold's end
    assert set(range(k_event, k_event + n)) <= holding <= set(range(k_event, k_event + n + 1))


@pytest.mark.parametrize("event", ["skip", "repeat"])
def test_a_law_that_cancels_a_skip_holds_its_adaptation_as_long_as_it_says(event: str) -> None:
    """The ARC's control set (skip_cancel): skip_hold_s from a skipped tick; a repeated
    sample holds for the bench's own hold_after_late_s as before."""
    step = ControlStep(CFG, "arc", "control", 0.0)
    hold_s = step.controller.skip_hold_s if event == "skip" else step.hold_after_late_s
    assert step.controller.skip_hold_s == pytest.approx(CFG.arc["control"].skip_hold_ticks * DT)
    k_event = 100
    ticks = [k for k in range(160) if event != "skip" or k != k_event - 1]
    holding = set()
    for k in ticks:
        step(k * DT, 0.0, P, repeat=event == "repeat" and k == k_event)
        if step.controller.hold_adaptation:
            holding.add(k)
    n = round(hold_s / DT)
    assert set(range(k_event, k_event + n)) <= holding <= set(range(k_event, k_event + n + 1))


def test_the_step_and_the_loop_know_a_controller_only_through_its_protocol() -> None:
    """No Any, hasattr or getattr in ControlStep or the loop: rac_core.controller.Controller."""
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parents[2] / "bench"
    for name in ("control_step.py", "loop.py", "slow_frames.py", "realtime.py", "lockstep.py"):
        tree = ast.parse((root / name).read_text())
        called = {n.func.id for n in ast.walk(tree)
                  if isinstance(n, ast.Call) and isinstance(n.func, ast.Name)}
        names = {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)}
        assert not called & {"hasattr", "getattr"}, name
        assert "Any" not in names, name


def test_a_command_that_reached_the_valve_late_is_reported_to_the_law_as_missed() -> None:
    """Real time: the command of tick 10 went out 1.3 ms after its sample, past tick 11's
    instant; the valve held tick 9's over tick 11, so the law hears their difference."""
    step = ControlStep(CFG, "arc", "bench", 0.0, realtime=True)
    law = step.controller
    update = law.update
    heard = []

    def spy(*args):
        heard.append(law.missed_command)
        return update(*args)

    law.update = spy  # type: ignore[method-assign]
    sent = []
    for k in range(13):
        t = k * DT
        t_now = t + (1.3e-3 if k == 10 else 0.3e-3)
        sent.append(step(t, 1e-6 * k, P, t_sample=t, t_now=t_now))
    assert sent[10] != sent[9]
    assert heard[11] == sent[10] - sent[9]
    assert heard[:11] == [0.0] * 11 and heard[12] == 0.0 and law.missed_command == 0.0


def test_the_arc_adds_the_missed_command_to_its_next_one() -> None:
    a = ControlStep(CFG, "arc", "full", 0.0).controller
    b = ControlStep(CFG, "arc", "full", 0.0).controller
    ref, x = (0.0, 0.01, 0.0, 0.0), (0.0, 0.01, 0.0)
    for _ in range(5):
        ua, ub = a.update(ref, x, P, DT), b.update(ref, x, P, DT)
        assert ua == ub
    b.missed_command = 0.25
    ua, ub = a.update(ref, x, P, DT), b.update(ref, x, P, DT)
    assert ub - ua == pytest.approx(0.25, abs=1e-12) and b.missed_command == 0.0


def _realtime_ramp(feed: dict[int, tuple[int, int]], ticks: int = 260, v: float = 0.06,
                   counted: bool = False, step_out: list | None = None,
                   holds: list | None = None) -> list:
    """A real-time control step following y = v*t, each tick k given the sample of tick k
    with its timestamps, or ``feed[k]`` = (the tick whose sample it gets, the loop's offset
    guess); a sample already used is given again as a repeat. ``counted``: the alive
    counter's step is given too (the sensor sent every tick's). Returns the records;
    ``holds`` gets each tick's ``hold_adaptation``."""
    dp = 400.0 * v / CFG.cylinder.area
    p = (35e5 + dp / 2, 35e5 - dp / 2, 70e5, 1e5)
    step = ControlStep(CFG, "arc", "bench", 0.0, realtime=True)
    used, records = -1, []
    for k in range(ticks):
        j, guess = feed.get(k, (k, 0))
        t = k * DT
        sent = j - used if counted and used >= 0 and j != used else None
        step(t, v * j * DT, p, t_sample=j * DT, t_now=t + 0.35e-3, repeat=j == used,
             ahead=guess, sent=sent)
        used = j
        records.append(step.record)
        if holds is not None:
            holds.append(step.controller.hold_adaptation)
    if step_out is not None:
        step_out.append(step)
    return records


def test_a_late_tick_that_found_the_next_sample_estimates_it_at_its_instant() -> None:
    """Tick 200 woke late and found tick 201's sample in (the loop's guess: one ahead); tick
    201 has no newer one. The estimate stays on the ramp; taken as tick 200's, the
    sample read as a jump (v_hat about doubled, then dropped)."""
    v = 0.06
    late = _realtime_ramp({200: (201, 1), 201: (201, 0)})
    assert late[200].y == pytest.approx(v * 201 * DT, abs=2e-6)  # of 201, the sample's instant
    assert late[201].y == pytest.approx(v * 201 * DT, abs=2e-6)  # no time update past it
    for rec in late[200:205]:
        assert rec.v == pytest.approx(v, rel=0.05)
    # the log pairs it with the reference at its instant
    assert late[200].y_d == pytest.approx(_realtime_ramp({}, ticks=202)[201].y_d, abs=1e-12)


def test_a_late_sample_the_timestamps_took_for_the_ticks_own_fits_where_it_was_taken() -> None:
    """Tick 199's sample came late: tick 199 repeated tick 198's, and tick 200 got 199's with
    timestamps that look like its own. Where the piston was says which instant it is of."""
    v = 0.06
    late = _realtime_ramp({199: (198, 0), 200: (199, 0)})
    assert late[200].y == pytest.approx(v * 199 * DT, abs=2e-6)
    for rec in late[199:205]:
        assert rec.v == pytest.approx(v, rel=0.05)
    # and a sample that fits its timestamps' instant is taken there
    on_time = _realtime_ramp({})
    assert on_time[200].y == pytest.approx(v * 200 * DT, abs=2e-6)


def test_skipped_ticks_leave_every_sample_at_its_own_instant(monkeypatch) -> None:
    """benchmarks/delay_study.py's emulation, full plant, 5 % skipped ticks, 3 s: every sample
    is of its tick. A held tick rings the plant, the estimate's next position is off by a few
    posterior sigmas, and the innovation's sigma must include the velocity's uncertainty over
    the step (StateEstimator.misfit): with the posterior P00 alone 181 samples were taken for
    a neighbouring instant, the estimate locked a tick off and the error went to 12.7 um."""
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
    from delay_study import run

    moved = []
    associate = ControlStep._associate

    def counted(self, ym, guess):  # type: ignore[no-untyped-def]
        at = associate(self, ym, guess)
        if abs(at - guess) > 0.5 * DT:
            moved.append(round((at - guess) / DT))
        return at

    monkeypatch.setattr(ControlStep, "_associate", counted)
    rms = run("full", "bench", "arc", 0.0, CFG, seconds=3.0, seed=3, p_skip=0.05)
    assert moved == []
    assert rms < 0.7  # measured 0.53 um (0.44-0.53 with seeds 1-4)


def test_an_estimate_a_tick_off_is_set_back_by_the_timestamps() -> None:
    """Samples a tick newer than their timestamps say, in a row from tick 150: the first fit
    the next instant, and an estimate placed there fits every later one there too; after
    OVERRULE_MAX in a row the timestamps' instant is taken, and the log pairs each sample
    with its tick's reference again (not the next tick's, as a locked-off estimate would)."""
    from bench.control_step import OVERRULE_MAX

    v = 0.06
    records = _realtime_ramp({k: (k + 1, 0) for k in range(150, 260)})
    on_time = _realtime_ramp({})
    assert OVERRULE_MAX == 3
    for k in range(150, 150 + OVERRULE_MAX):  # placed at the instant they fit
        assert records[k].y_d == pytest.approx(on_time[k + 1].y_d, abs=1e-12)
    for k in range(200, 260):  # then at their timestamps' instant
        assert records[k].y_d == pytest.approx(on_time[k].y_d, abs=1e-12)
        assert records[k].v == pytest.approx(v, rel=0.05)


def test_a_sample_two_ticks_older_than_its_tick_after_a_stall_is_placed_there() -> None:
    """Ticks 200 and 201 had no new sample (the simulator stalled); tick 202 gets tick 200's
    with timestamps of a fresh one (seen over udp_multicast: a 184 um spike at 92 mm/s).
    The estimate goes back to the last sample's instant and steps from there."""
    v = 0.06
    records = _realtime_ramp({200: (199, 0), 201: (199, 0), 202: (200, 0)})
    assert records[202].y == pytest.approx(v * 200 * DT, abs=2e-6)
    for rec in records[199:210]:
        assert rec.v == pytest.approx(v, rel=0.05)


def test_where_the_alive_counter_agrees_with_the_timestamps_the_sample_stays_there() -> None:
    """Tick 200 gets tick 201's sample, the timestamps say its own: the counter stepped by 2
    (the sensor sent 200's and 201's) where the timestamps make it one tick: they disagree,
    and the sample goes where it fits (201). Where the counter agrees with the guess the
    guess is taken, whatever the fit (a ringing loop's estimate misses by many sigma)."""
    v = 0.06
    steps: list = []
    records = _realtime_ramp({200: (201, 0)}, counted=True, step_out=steps)
    assert records[200].y == pytest.approx(v * 201 * DT, abs=2e-6)
    assert steps[0].samples_moved == 1
    steps.clear()
    _realtime_ramp({}, counted=True, step_out=steps)
    assert steps[0].samples_moved == 0


def test_no_adapting_for_a_while_after_a_sample_placed_off_its_timestamps() -> None:
    """Tick 200 gets tick 201's sample with timestamps of its own (no late tick, no repeat
    before it; tick 201 then gets it again): placed at 201, and the adaptation holds from
    tick 200 for hold_after_late_s, as after a late tick; a run whose samples all fit their
    timestamps never holds."""
    holds: list[bool] = []
    steps: list = []
    _realtime_ramp({200: (201, 0)}, counted=True, step_out=steps, holds=holds)
    assert steps[0].samples_moved == 1
    hold_ticks = round(steps[0].hold_after_late_s / DT)
    assert not any(holds[:200])
    assert all(holds[200:200 + hold_ticks]) and not any(holds[200 + hold_ticks + 1:])
    holds.clear()
    _realtime_ramp({}, counted=True, holds=holds)
    assert not any(holds)
