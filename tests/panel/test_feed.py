"""The panel's data feed: the ring, the cursor (decimation without gaps or repeats), the
window, the statistics; the log rows as the panel's columns; requests the server refuses."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench.loop import BUS_LOG_COLUMNS
from bench.panel.feed import COLUMNS, INDEX, Feed, histogram, percentiles
from bench.panel.hub import TIMING_EDGES, Hub, LogRows


def rows(t0: int, n: int, dt: float = 1e-3) -> np.ndarray:
    r = np.full((n, len(COLUMNS)), np.nan)
    r[:, 0] = (np.arange(t0, t0 + n)) * dt
    r[:, INDEX["y"]] = np.arange(t0, t0 + n)  # the row's absolute index
    return r


def test_since_joins_successive_calls_without_gap_or_repeat() -> None:
    f = Feed(1000)
    cursor, got = 0, []
    for n in (3, 17, 1, 0, 29, 250):
        f.extend(rows(f.count, n))
        out, cursor = f.since(cursor, stride=10)
        got += out[:, INDEX["y"]].tolist()
    assert got == list(range(0, 300, 10))


def test_since_from_a_cursor_older_than_the_ring_starts_at_its_oldest_row() -> None:
    f = Feed(100)
    f.extend(rows(0, 250))
    out, cursor = f.since(0, stride=1)
    assert cursor == 250 and out[:, INDEX["y"]].tolist() == list(range(150, 250))
    assert f.since(cursor)[0].shape[0] == 0


def test_the_ring_wraps_and_an_oversized_block_keeps_its_newest_rows() -> None:
    f = Feed(64)
    for start in range(0, 500, 37):
        f.extend(rows(start, 37))
    assert f.count == 14 * 37
    out, _ = f.since(0)
    assert out[:, INDEX["y"]].tolist() == list(range(f.count - 64, f.count))
    f.extend(rows(f.count, 1000))
    out, _ = f.since(0)
    assert out[:, INDEX["y"]].tolist() == list(range(f.count - 64, f.count))


@pytest.mark.parametrize(("seconds", "max_points"), [(1.0, 100), (0.5, 1000), (10.0, 7),
                                                     (math.inf, 50)])
def test_window_keeps_the_last_seconds_at_most_max_points_newest_last(seconds, max_points):
    f = Feed(5000)
    f.extend(rows(0, 3000))
    w = f.window(seconds, max_points)
    t = w[:, 0]
    assert len(w) <= max_points
    assert t[-1] == pytest.approx(2.999)  # the newest row is always in
    assert t[0] >= 2.999 - seconds - 1e-9
    assert np.all(np.diff(t) > 0)
    full = 3000 if math.isinf(seconds) else min(3000, round(seconds / 1e-3) + 1)
    assert len(w) >= min(max_points, full) // 2  # decimated, not emptied


def test_window_of_an_empty_feed_and_bad_arguments() -> None:
    f = Feed(10)
    assert f.window(1.0, 10).shape == (0, len(COLUMNS))
    with pytest.raises(ValueError):
        f.since(0, stride=0)
    with pytest.raises(ValueError):
        f.window(1.0, 0)
    with pytest.raises(ValueError):
        f.extend(np.zeros((2, 3)))


def test_percentiles_and_histogram_skip_nan() -> None:
    x = np.r_[np.linspace(0, 1e-3, 101), [np.nan] * 5]
    p = percentiles(x)
    assert p["n"] == 101 and p["p50"] == pytest.approx(0.5e-3) and p["max"] == 1e-3
    assert math.isnan(percentiles(np.full(3, np.nan))["p99"])
    h = histogram(np.r_[x, [1.0]], TIMING_EDGES)  # 1 s lands in the last bin
    assert sum(h) == 102 and h[-1] >= 1


def test_log_rows_map_columns_error_and_estimates_into_their_box() -> None:
    cols = list(BUS_LOG_COLUMNS)
    data = np.zeros((2, len(cols)))
    data[:, cols.index("y")] = [0.011, 0.012]
    data[:, cols.index("y_d")] = [0.010, 0.010]
    data[:, cols.index("eta_hat")] = [1.0, 3.0]
    data[:, cols.index("state")] = 3
    conv = LogRows(cols, {"eta_h": (1.0, 5.0)})
    out = conv.convert(data)
    assert conv.labels == ["eta_hat"]
    assert out[:, INDEX["e"]] == pytest.approx([0.001, 0.002])
    assert out[:, INDEX["est1"]] == pytest.approx([0.0, 0.5])
    assert np.isnan(out[:, INDEX["est2"]]).all()
    assert (out[:, INDEX["state"]] == 3).all()


def test_hub_history_and_the_server_refusing_what_the_state_cannot_take() -> None:
    sent = []
    hub = Hub("bus")
    hub.command = lambda op, req: sent.append(op)
    hub.set_state(3, 0, 0.0)
    hub.set_state(5, 8, 1.5)  # RUNNING -> SAFE [OPERATOR_STOP]
    assert hub.transitions == ["t 1.500 s: RUNNING -> SAFE [OPERATOR_STOP]"]
    hub.action('{"op": "arm"}')  # SAFE takes no ARM
    hub.action('{"op": "reset"}')
    hub.action('{"op": "set", "name": "gain.k1", "value": 1}')  # the controller decides
    hub.action("not json")
    assert sent == ["reset", "set"]
    assert [o["text"] for o in hub.outcomes] == ["ARM not taken in SAFE", "not a request"]
    recorded = Hub("log", live=False)
    recorded.command = lambda op, req: sent.append(op)
    recorded.action('{"op": "stop"}')
    assert sent == ["reset", "set"] and "no controls" in recorded.outcomes[0]["text"]


def test_the_demo_process_and_the_loop_import_no_web_server() -> None:
    """`rac demo --panel` keeps aiohttp in the panel's own process."""
    import subprocess
    import sys

    code = ("import sys, bench.cli.main, bench.loop, bench.panel.launch, bench.panel.sources; "
            "bad = [m for m in ('aiohttp', 'playwright') if m in sys.modules]; "
            "sys.exit(f'imported: {bad}' if bad else 0)")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_a_recorded_run_loads_with_its_states_and_decisions(tmp_path) -> None:
    from bench.live_params import LiveParams, LiveParamSpec
    from bench.logfile import write_csv
    from bench.panel.sources import load_run
    from dbc.enums import ControllerState, ParamResult

    cols = list(BUS_LOG_COLUMNS)
    data = np.zeros((300, len(cols)))
    data[:, cols.index("t")] = np.arange(300) * 1e-3
    data[:, cols.index("state")] = 3
    data[200:, cols.index("state")] = 5
    data[200:, cols.index("fault")] = 8
    write_csv(tmp_path / "log.csv", cols, data)
    live = LiveParams((LiveParamSpec("gain.k1", 1.0, 2.0),), {})
    live.request((ParamResult.ACCEPTED, 0, 1.5))
    live.tick(150, 0.15, ControllerState.RUNNING, None)
    live.write(tmp_path)
    hub = Hub("log", [{"name": "gain.k1", "value": None}], live=False)
    load_run(tmp_path, hub)
    assert hub.feed.count == 300
    assert hub.state == "SAFE" and hub.fault == "OPERATOR_STOP"
    assert hub.transitions == ["t 0.200 s: RUNNING -> SAFE [OPERATOR_STOP]"]
    assert [(d["tick"], d["result"]) for d in hub.decisions] == [(150, "ACCEPTED")]
    assert hub.params[0]["value"] == 1.5
