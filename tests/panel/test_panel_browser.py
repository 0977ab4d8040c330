"""The panel in a real browser: Playwright driving Debian's Chromium, headless, against a
virtual-time run (tests/panel/harness.py), fed from the bus and from the demo's log tap.

The page loads; the plots advance with the run's data; the state shows; Stop, Reset and Arm
change the supervisor's state and the page shows it (each button only when the state takes
it); a gain change within its bounds is applied (ramped) and logged with its tick, one
outside them is refused, on the page, in the controller and in params.csv.

Set PANEL_SCREENSHOT=PATH to save a screenshot of the page (docs/figures/panel.png).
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

    if os.environ.get("PANEL_SCREENSHOT") and run.source == "tap":
        time.sleep(1.0)
        page.screenshot(path=os.environ["PANEL_SCREENSHOT"], full_page=True)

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

    page.close()
    run.close()
    rows = list(csv.DictReader((tmp_path / "run" / "params.csv").open()))
    assert [(r["name"], r["result"]) for r in rows] == [
        ("gain.k1", "ACCEPTED"), ("gain.k1", "OUT_OF_BOUNDS")]
    assert all(int(r["tick"]) > 0 for r in rows)
