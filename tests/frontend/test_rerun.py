"""Open in Rerun: the run page opens the viewer served from this machine on the run's recording."""

from __future__ import annotations

import re
from urllib.parse import unquote, urlsplit

import pytest

from tests.frontend.conftest import TINY, screenshot
from tests.support.server import LiveServer, wait_until

# Real Chromium: in `make test`, not in `make check`.
pytestmark = pytest.mark.browser

LOCAL = {"127.0.0.1", "localhost", "[::1]", "::1"}
#: What the viewer's page asks the internet for (blocked here: nothing leaves the machine).
KNOWN_EXTERNAL = (
    "fonts.googleapis.com",  # web font
    "fonts.gstatic.com",
    "tel.rerun.io",  # telemetry
    "api.github.com/repos/rerun-io/rerun/releases",  # version check
)


def finished_run(server: LiveServer) -> int:
    with server.client() as api:
        run = api.post("/runs", json={"config": TINY}).json()["runs"][0]
        wait_until(
            lambda: api.get(f"/runs/{run['id']}").json()["status"] == "succeeded",
            120,
            0.5,
            "the run to succeed",
        )
    return run["id"]


def test_open_in_rerun_loads_the_recording_from_this_machine(page, server: LiveServer) -> None:
    run_id = finished_run(server)
    blocked: list[str] = []
    fetched: list[tuple[str, int]] = []

    def only_local(route) -> None:
        if urlsplit(route.request.url).hostname in LOCAL:
            route.continue_()
        else:
            blocked.append(route.request.url)
            route.abort()

    page.context.route("**/*", only_local)
    page.context.on("response", lambda r: fetched.append((r.url, r.status)))
    page.goto(f"/#/runs/{run_id}")
    button = page.get_by_role("button", name="Open in Rerun")
    with page.context.expect_page() as popup_info:
        button.click()
    viewer = popup_info.value
    viewer.wait_for_url(re.compile(r"^http://127\.0\.0\.1:\d+/\?url="))
    assert "recording.rrd" in unquote(viewer.url)
    recording = f"/api/runs/{run_id}/recording.rrd"
    # Playwright delivers events only while it is called: poll with its own wait.
    for _ in range(120):
        if any(recording in url and status == 200 for url, status in fetched):
            break
        viewer.wait_for_timeout(500)
    assert any(recording in url and status == 200 for url, status in fetched), fetched
    viewer.wait_for_timeout(3000)  # let the viewer decode and draw it
    viewer.screenshot(path=str(screenshot(page, "rerun-run-page").with_name("rerun-viewer.png")))
    failed = [u for u, s in fetched if s >= 400]
    assert not failed, failed
    unexpected = [u for u in blocked if not any(k in u for k in KNOWN_EXTERNAL)]
    assert not unexpected, unexpected
    # The download link names the file the command opens.
    link = page.get_by_role("link", name="Recording")
    assert link.get_attribute("download") == f"run-{run_id}.rrd"
    assert f"rerun run-{run_id}.rrd" in link.get_attribute("title")


def test_compare_opens_two_recordings_side_by_side(page, server: LiveServer) -> None:
    first, second = finished_run(server), finished_run(server)
    page.goto(f"/#/compare?runs={first},{second}")
    page.get_by_role("link", name="Open in Rerun").click()
    page.wait_for_url(f"**/#/rerun?runs={first},{second}")
    frames = page.locator("iframe.rerun-frame")
    frames.first.wait_for()
    assert frames.count() == 2
    for frame, run_id in zip(frames.all(), (first, second), strict=True):
        src = unquote(frame.get_attribute("src"))
        assert re.match(r"^http://127\.0\.0\.1:\d+/\?url=", src), src
        assert f"/api/runs/{run_id}/recording.rrd" in src
    assert page.get_by_role("link", name=f"Run #{first}").is_visible()
