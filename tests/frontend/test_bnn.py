"""The BNNs page (#/bnn) on the real server: train from the form, see progress, then Fig. 2."""

from __future__ import annotations

import pytest

from tests.frontend.conftest import screenshot
from tests.support.server import LiveServer

# Real Chromium: in `make test`, not in `make check`.
pytestmark = pytest.mark.browser


def test_bnn_page_trains_and_draws_the_grid(page, server: LiveServer) -> None:
    page.goto("/#/bnn")
    page.wait_for_selector("#bnn-form")
    assert page.locator('[data-nav="bnn"].active').count() == 1
    page.fill("#bnn-n_samples", "120")
    page.fill("#bnn-grid", "20")
    page.click("#bnn-train")
    page.wait_for_selector('#bnn-status[data-status="running"]')
    assert page.locator("#bnn-progress tr[data-model]").count() == 6
    page.wait_for_selector('#bnn-status[data-status="succeeded"]', timeout=180_000)
    page.wait_for_selector("#bnn-plot[data-job] .main-svg")
    # 6 panels x 2 rows of heatmaps; every model's accuracy in its row.
    assert page.locator("#bnn-plot .heatmaplayer .hm").count() >= 12
    with server.client() as api:
        job = api.get("/bnn/moons").json()["job"]
    assert job["config"]["n_samples"] == 120 and job["config"]["grid"] == 20
    for p in job["progress"]:
        row = page.locator(f'#bnn-progress tr[data-model="{p["model"]}"]')
        assert f"{p['accuracy']:.3f}" in row.inner_text()
    screenshot(page, "bnn")


def test_bnn_page_shows_a_refused_request(page) -> None:
    page.goto("/#/bnn")
    page.wait_for_selector("#bnn-form")
    page.evaluate("document.querySelector('#bnn-n_samples').removeAttribute('max')")
    page.fill("#bnn-n_samples", "5000")
    page.click("#bnn-train")
    page.wait_for_selector(".toast >> text=n_samples")
