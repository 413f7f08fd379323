"""Browser fixtures: the project's one server harness (tests/support: a real
`ugarl serve --workers 1`, API + UI + one training worker, on a temporary SQLite
database) and headless Debian Chromium driven by Playwright.

Nothing is mocked: runs launched from the UI are trained by the real worker.
Screenshots of each view go to artifacts/screenshots/ (git-ignored).
"""

# Inline JavaScript and Markdown read better unwrapped.
# ruff: noqa: E501

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.support.server import REPO, LiveServer

SCREENSHOTS = REPO / "artifacts" / "screenshots"
CHROMIUM = os.environ.get("UGARL_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--no-first-run",
]

#: The form's "Tiny smoke test" preset: the reach_2d budget the tests launch (seconds on 2 cores).
TINY = {
    "task": "reach_2d",
    "critic": "mc_dropout",
    "steps": 300,
    "eval_every": 2,
    "eval_episodes": 2,
    "n_candidates": 64,
    "grid_size": 16,
    "batch_size": 64,
    "hidden": 64,
}


@pytest.fixture(scope="session")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    """The shared server (tests/support): API + UI + one real training worker."""
    srv = LiveServer(
        tmp_path_factory.mktemp("ugarl-ui"), workers=1, env={"UGARL_EVENTS_POLL_SECONDS": "0.5"}
    ).start()
    yield srv
    srv.stop()


@pytest.fixture(scope="session")
def browser() -> Iterator[object]:
    # make test installs both; a missing browser is a broken setup, not a reason to skip.
    from playwright import sync_api

    if not Path(CHROMIUM).exists():
        pytest.fail(f"no Chromium at {CHROMIUM}: run `make chromium` (make test does)")
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        try:
            yield b
        finally:
            b.close()


@pytest.fixture
def page(browser, server: LiveServer) -> Iterator[object]:
    """A fresh page at laptop size; uncaught page errors fail the test."""
    ctx = browser.new_context(viewport={"width": 1440, "height": 900}, base_url=server.url)
    pg = ctx.new_page()
    pg.set_default_timeout(20_000)
    errors: list[str] = []
    pg.on("pageerror", lambda e: errors.append(f"pageerror: {e}"))
    pg.on(
        "console",
        lambda m: errors.append(f"console.error: {m.text}") if m.type == "error" else None,
    )
    pg.ugarl_errors = errors  # type: ignore[attr-defined]
    try:
        yield pg
    finally:
        ctx.close()
    # 4xx responses the tests provoke on purpose log a console error in Chromium ("Failed to load resource")
    real = [e for e in errors if "Failed to load resource" not in e]
    assert not real, "errors in the page:\n" + "\n".join(real)


def screenshot(page, name: str) -> Path:
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    path = SCREENSHOTS / f"{name}.png"
    # sticky bars would be painted mid-page in a full-page capture
    page.evaluate(
        """() => { const s = document.createElement('style'); s.id = '__capture';
             s.textContent = '.topbar, .form-side { position: static !important; }';
             document.head.appendChild(s); }"""
    )
    page.screenshot(path=str(path), full_page=True)
    page.evaluate("() => document.getElementById('__capture')?.remove()")
    return path
