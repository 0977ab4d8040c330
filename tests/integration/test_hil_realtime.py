"""`rac sim` and `rac run` as separate processes in real time, 10 s over udp_multicast.

Loose bounds only (the machines are shared and noisy): both run to the end, overruns are
counted and reported, and the loop tracks within its bound (50 um on the control model; the
ARC on the full model within 10 um: 0.55-0.67 um measured at 0.1 % late ticks, docs/controller.md;
offline, bursts of 10 held ticks every 0.5 s give 9.3 um: one in the judged half, about 3 um).
Tracking is only judged when the machine kept the timing the controller tolerates: at most 2%
overruns on either side and at most the late ticks (a tick whose command misses the
simulator's next sample instant) it rides through in benchmarks/delay_study.py (the RAC about
1%, the PID far more), and the ARC, which rides through 5% there (0.9 um), on 1%: on a loaded
machine late ticks and overruns come in bursts that delay_study's independent ones do not have
(1.2-5.5 um at 1-4.5 % late ticks). Within the judged second half, a burst (more than 5 late,
stale or skipped ticks in 100 ms: beyond the 5 % the ARC is specified to ride through) and the
0.3 s after it are left out of the RMS; the rest is judged, when it is at least half of it.
Otherwise, and when the supervisor stops the run for an overrun burst or stale feedback
(docs/safety.md), the test says so and skips the tracking judgement instead of failing on a
slow day (timing goals live in benchmarks/bench_loop.py).
"""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from bench.logfile import read_csv
from bench.report import position_source, summary
from tests.support.hil import sim_and_run

pytestmark = [pytest.mark.integration, pytest.mark.realtime]

BUS = ["--interface", "udp_multicast"]
DURATION = 10.0


@pytest.mark.parametrize(("controller", "plant", "gains", "late_limit", "bound_um"), [
    ("rac", "control", "control", 0.01, 50.0),
    # 10 s of real time each: the RAC's run stays in `make test`, these in `make test-slow`
    pytest.param("pid", "control", "control", 1.0, 50.0, marks=pytest.mark.slow),
    pytest.param("arc", "full", "bench", 0.01, 10.0, marks=pytest.mark.slow),
])
def test_realtime_run_over_the_bus(tmp_path, controller, plant, gains, late_limit,
                                   bound_um) -> None:
    log_dir = tmp_path / "rt"
    done = sim_and_run(
        [*BUS, "--mode", "realtime", "--plant", plant],
        [*BUS, "--mode", "realtime", "--gains", gains, "--controller", controller,
         "--duration", str(DURATION), "--log", str(log_dir), "--no-report"],
        tmp_path,
        timeout=120.0,
    )
    assert "sim-exit 0" in done.stdout, done.stdout + done.stderr
    meta = json.loads((log_dir / "meta.json").read_text())["extra"]
    n = round(DURATION * 1000)
    # it runs to the end: every tick either ran or was counted as an overrun
    assert meta["ticks"] + meta["overruns"] == n
    assert f"{meta['overruns']} overruns" in done.stdout  # reported
    log = read_csv(log_dir / "log.csv")
    assert len(log) == meta["ticks"]
    sim_err = tmp_path / "sim.err"
    sim_overruns = _sim_overruns(sim_err.read_text() if sim_err.exists() else "") or 0
    timing = (f"controller {meta['overruns']}, simulator {sim_overruns} overruns of {n}, "
              f"{100 * _late_fraction(log):.1f}% late ticks")
    if done.returncode in (4, 5) and meta.get("fault") in ("OVERRUN", "RX_TIMEOUT", "RX_JITTER"):
        pytest.skip(f"machine could not hold 1 kHz ({timing}): the supervisor stopped the run "
                    f"({meta['fault']}: {meta.get('fault_message')}), as it must")
    assert done.returncode == 0, done.stdout + done.stderr
    if meta["overruns"] > 0.02 * n or sim_overruns > 0.02 * n or _late_fraction(log) > late_limit:
        pytest.skip(f"machine could not hold 1 kHz ({timing}); tracking not judged")
    judged = _in_spec(log)
    half = np.asarray(log["t"]) >= 0.5 * (log["t"][0] + log["t"][-1])
    if judged[half].mean() < 0.5:
        pytest.skip(f"timing bursts over half of the judged half ({timing}); not judged")
    e = (np.asarray(log[position_source(log)]) - np.asarray(log["y_d"]))[half & judged]
    rms_um = float(np.sqrt(np.mean(e * e))) * 1e6
    whole = summary(log)["rms_error_second_half_um"]
    assert rms_um <= bound_um, (f"{timing}; second half {whole:.2f} um, judged "
                                f"{100 * judged[half].mean():.0f} % of it")


#: A burst: more late, stale or skipped ticks in one 100 ms window than the 5 % the ARC rides
#: through in delay_study (independent events); outside that spec, and judged only after it
#: has settled (seen on a shared machine: the simulator stalling 2-4 ms again and again for
#: 50 ms, with controller overruns, 16 um second-half RMS from it, 0.6 um elsewhere).
BURST_WINDOW_S = 0.1
BURST_EVENTS = 5
SETTLE_S = 0.3


def _in_spec(log) -> np.ndarray:
    """Per row: False within a burst's window and SETTLE_S after it."""
    t = np.asarray(log["t"], dtype=float)
    dt = float(np.median(np.diff(t)))
    skipped = np.concatenate([[0], np.maximum(np.round(np.diff(t) / dt) - 1, 0)])
    events = np.cumsum(skipped + _late(log))
    start = np.searchsorted(t, t - BURST_WINDOW_S)
    burst = events - np.concatenate([[0], events])[start] > BURST_EVENTS
    ok = np.ones(len(t), dtype=bool)
    for k in np.flatnonzero(burst):
        ok[(t >= t[k] - BURST_WINDOW_S) & (t <= t[k] + SETTLE_S)] = False
    return ok


def _late(log) -> np.ndarray:
    """Per row: its command went out too late for the simulator's next sample instant."""
    sent_after_sample = np.asarray(log["fb_age_s"]) + np.asarray(log["compute_s"])
    return ~(sent_after_sample < 0.9e-3)


def _late_fraction(log) -> float:
    return float(np.mean(_late(log)))


def _sim_overruns(text: str) -> int | None:
    found = re.findall(r"overruns (\d+)", text)
    return int(found[-1]) if found else None
