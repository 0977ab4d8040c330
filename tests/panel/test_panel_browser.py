"""The panel in a real browser: Playwright driving Debian's Chromium, headless, against a
virtual-time run (tests/panel/harness.py), fed from the bus and from the demo's log tap.

The page loads; the plots advance with the run's data; the state shows; Stop, Reset and Arm
change the supervisor's state and the page shows it (each button only when the state takes
it); a gain change within its bounds is applied (ramped) and logged with its tick, one
outside them is refused, on the page, in the controller and in params.csv.

Set PANEL_SCREENSHOT=PATH to save a screenshot of the page (docs/figures/panel.png; a PATH
with ``{source}`` saves one per feed), PANEL_LOG_SCREENSHOT=PATH one of a recorded run.
"""

from __future__ import annotations

import csv
import os
import shutil
import time

import pytest

pytest.importorskip("aiohttp", reason="the panel extra: pip install -e '.[panel]'")
playwright_api = pytest.importorskip("playwright.sync_api",
                                     reason="pip install -e '.[panel-test]'")

from dbc.enums import ControllerState  # noqa: E402
from tests.panel.harness import PanelRun  # noqa: E402

CHROMIUM = os.environ.get("CHROMIUM") or shutil.which("chromium") or shutil.which(
    "chromium-browser")
if CHROMIUM is None:
    if os.environ.get("CI"):
        raise RuntimeError("CI needs Chromium for the panel's browser tests (apt: chromium)")
    pytest.skip("no Chromium (apt-get install chromium)", allow_module_level=True)

pytestmark = pytest.mark.browser
S = ControllerState


@pytest.fixture(scope="module")
def browser():
    with playwright_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, headless=True,
                              args=["--no-sandbox", "--disable-gpu"])
        yield b
        b.close()


@pytest.fixture(params=["bus", "tap"])
def run(request, tmp_path, monkeypatch):
    r = PanelRun(tmp_path / "run", request.param, monkeypatch).start()
    yield r
    r.close()


def wait_until(pred, timeout=20.0, what="condition"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def test_the_page_shows_the_run_and_its_controls_act(run, browser, tmp_path) -> None:
    page = browser.new_page(viewport={"width": 1500, "height": 1050})
    page.goto(run.url)
    state = page.locator("#state")
    # the state shows: auto-armed, RUNNING, and only Stop is offered
    playwright_api.expect(state).to_have_text("RUNNING", timeout=20_000)
    assert page.locator("#btn-stop").is_visible()
    assert not page.locator("#btn-arm").is_visible()
    assert not page.locator("#btn-reset").is_visible()
    assert page.locator(".plot canvas").count() >= 5
    # the plots advance with the run's data (the page's t and the run's both move)
    t1 = page.evaluate("window.panel.lastT")
    k1 = run.node.k
    wait_until(lambda: page.evaluate("window.panel.lastT") > t1 + 0.5, what="t to advance")
    assert run.node.k > k1
    n_points = page.evaluate("window.panel.data[0].length")
    assert n_points > 10
    y = page.evaluate("window.panel.data[window.panel.cols['y']].slice(-5)")
    assert all(v is not None for v in y)
    assert page.evaluate("window.panel.ups") >= 0  # counted per second (not timed here)
    # the timing histograms advance: from the loop's log (tap) or its CTRL_TIMING_* windows
    # (bus); virtual time: lateness and compute read 0, so count the ticks they hold
    timing = "window.panel.status.timing.tick_late_s"
    n1 = page.evaluate(f"{timing}.n")
    wait_until(lambda: page.evaluate(f"{timing}.n") >= n1 + 300, what="the timing to advance")
    assert page.evaluate(f"{timing}.hist[0]") > 0
    if run.source == "bus":
        assert page.evaluate(f"{timing}.windows") >= 3
    playwright_api.expect(page.locator("#lab-tick_late_s")).to_contain_text("p99")
    playwright_api.expect(page.locator("#lab-compute_s")).to_contain_text("ticks")

    # a gain within its bounds: applied (ramped), logged with its tick; one outside refused
    row = page.locator('tr[data-name="gain.k1"]')
    row.locator("input").fill("150")
    row.locator("button.set").click()
    ok = page.locator('#decisions li[data-name="gain.k1"][data-result="ACCEPTED"]')
    playwright_api.expect(ok).to_have_count(1, timeout=20_000)
    wait_until(lambda: run.node.step.controller.gains.k1 == 150.0, what="the ramp's end")
    row.locator("input").fill("500")
    row.locator("button.set").click()
    bad = page.locator('#decisions li[data-name="gain.k1"][data-result="OUT_OF_BOUNDS"]')
    playwright_api.expect(bad).to_have_count(1, timeout=20_000)
    assert run.node.step.controller.gains.k1 == 150.0
    assert [(r[3], r[4], r[5]) for r in run.node.live.log] == [
        ("gain.k1", 150.0, "ACCEPTED"), ("gain.k1", 500.0, "OUT_OF_BOUNDS")]
    playwright_api.expect(row.locator(".now")).to_have_text("150")

    shot = os.environ.get("PANEL_SCREENSHOT", "")
    if shot and (run.source == "tap" or "{source}" in shot):  # PATH, or one per source
        time.sleep(1.0)
        page.screenshot(path=shot.format(source=run.source), full_page=True)

    # Stop -> SAFE; Reset -> READY; Arm -> RUNNING: the supervisor's and the page's
    page.locator("#btn-stop").click()
    playwright_api.expect(state).to_have_text("SAFE", timeout=20_000)
    assert run.node.sup.state is S.SAFE
    assert not page.locator("#btn-stop").is_visible()
    page.locator("#btn-reset").click()
    playwright_api.expect(state).to_have_text("READY", timeout=20_000)
    assert run.node.sup.state is S.READY
    page.locator("#btn-arm").click()
    playwright_api.expect(state).to_have_text("RUNNING", timeout=20_000)
    assert run.node.sup.state is S.RUNNING
    history = page.locator("#transitions li")
    playwright_api.expect(history.first).to_contain_text("RUNNING", timeout=20_000)
    texts = " | ".join(history.all_text_contents())
    assert "SAFE" in texts and "READY" in texts
    # each transition with its tick, the supervisor's (on the bus: CTRL_TRANSITION)
    last = run.node.sup.transitions[-1]
    assert last.to is S.RUNNING
    playwright_api.expect(history.first).to_contain_text(
        f"tick {last.tick} t {last.t:.3f} s: ARMED -> RUNNING", timeout=20_000)

    page.close()
    run.close()
    rows = list(csv.DictReader((tmp_path / "run" / "params.csv").open()))
    assert [(r["name"], r["result"]) for r in rows] == [
        ("gain.k1", "ACCEPTED"), ("gain.k1", "OUT_OF_BOUNDS")]
    assert all(int(r["tick"]) > 0 for r in rows)


def test_a_recorded_run_with_its_trace_shows_the_plots(browser, tmp_path, monkeypatch) -> None:
    """`rac panel --log DIR` on a run with a CAN trace (the harness records one, meta.json
    names it): the plots hold the run, the estimates within their bounds, the trace's frame
    rates, and the same with the trace alone (no log.csv)."""
    import threading

    from bench.cli.run import write_meta
    from bench.panel import free_port
    from bench.panel.hub import Hub
    from bench.panel.server import serve
    from bench.panel.sources import load_run

    r = PanelRun(tmp_path / "run", "bus", monkeypatch, pace_s=0.0, duration_s=1.5).start()
    r.loop.join(60)
    r.close()
    d = tmp_path / "run"
    assert write_meta(d, r.cfg, r.opts, r.node, extra={"trace": str(d / "trace.blf")})
    only = tmp_path / "trace-only"
    only.mkdir()
    shutil.copy(d / "trace.blf", only / "trace.blf")
    for where, rows in ((d, r.node.result.ticks), (only / "trace.blf", None)):
        hub = Hub("log", live=False)
        load_run(where, hub)
        port, stop = free_port(), threading.Event()
        up = threading.Event()
        server = threading.Thread(target=serve, args=(hub, port, lambda _p, up=up: up.set(),
                                                      stop.is_set), daemon=True)
        server.start()
        assert up.wait(20)
        page = browser.new_page(viewport={"width": 1500, "height": 1050})
        page.goto(f"http://127.0.0.1:{port}/")
        playwright_api.expect(page.locator("#source")).to_have_text("recorded run")
        playwright_api.expect(page.locator("#state")).to_have_text("SAFE", timeout=20_000)
        wait_until(lambda page=page: page.evaluate(
            "window.panel.data.length ? window.panel.data[0].length : 0") > 100,
            what="the plots to fill")
        y = page.evaluate("window.panel.data[window.panel.cols['y']].slice(-50)")
        assert all(v is not None for v in y)
        assert hub.feed.count == rows if rows is not None else hub.feed.count > 1000
        if rows is not None:  # the log: the ARC's estimates within their boxes, from meta.json
            assert len(hub.est_labels) == 5
            est = page.evaluate("window.panel.data[window.panel.cols['est1']].slice(-50)")
            assert all(v is not None and -0.01 <= v <= 1.01 for v in est)
        playwright_api.expect(page.locator("#rates")).to_contain_text("POS_FB")
        playwright_api.expect(page.locator("#transitions li").first).to_contain_text(
            f"tick {r.node.sup.transitions[-1].tick} ")
        if os.environ.get("PANEL_LOG_SCREENSHOT") and rows is not None:
            page.screenshot(path=os.environ["PANEL_LOG_SCREENSHOT"], full_page=True)
        page.close()
        stop.set()
        server.join(10)
