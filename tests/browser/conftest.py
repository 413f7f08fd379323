"""Browser fixtures: a real `ugarl serve --workers 1` (API + UI + one training worker)
on a temporary SQLite database, and headless Debian Chromium driven by Playwright.

Nothing is mocked: runs launched from the UI are trained by the real worker.
Screenshots of each view go to artifacts/screenshots/ (git-ignored).
"""

# Inline JavaScript and Markdown read better unwrapped.
# ruff: noqa: E501

from __future__ import annotations

import contextlib
import os
import shutil
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

REPO = Path(__file__).resolve().parents[2]
SCREENSHOTS = REPO / "artifacts" / "screenshots"
CHROMIUM = os.environ.get("UGARL_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--no-first-run",
]

#: The tiny reach_2d budget the tests launch (a few seconds on a busy 2-core machine).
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


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ugarl() -> list[str]:
    exe = Path(sys.executable).with_name("ugarl")
    if exe.exists():
        return [str(exe)]
    found = shutil.which("ugarl")
    return [found] if found else [sys.executable, "-m", "worker.cli.main"]


class Server:
    def __init__(self, url: str, proc: subprocess.Popen[bytes], log: Path) -> None:
        self.url = url
        self.proc = proc
        self.log = log

    def api(self) -> httpx.Client:
        return httpx.Client(base_url=self.url + "/api", timeout=30)

    def log_text(self) -> str:
        return self.log.read_text(errors="replace")[-4000:]


@contextlib.contextmanager
def run_server(tmp: Path, workers: int, token: str | None = None) -> Iterator[Server]:
    """`ugarl serve --port <free> --workers N [--token T]` on a fresh database in ``tmp``."""
    port = _free_port()
    env = {
        **os.environ,
        "DATABASE_URL": f"sqlite:///{tmp / 'experiments.db'}",
        "UGARL_DATA_DIR": str(tmp / "data"),
        "UGARL_EVENTS_POLL_SECONDS": "0.5",
    }
    env.pop("UGARL_TOKEN", None)
    args = ["serve", "--host", "127.0.0.1", "--port", str(port), "--workers", str(workers)]
    if token:
        args += ["--token", token]
    log = tmp / "serve.log"
    with log.open("wb") as f:
        proc = subprocess.Popen(
            [*_ugarl(), *args], cwd=REPO, env=env, stdout=f, stderr=subprocess.STDOUT
        )
    srv = Server(f"http://127.0.0.1:{port}", proc, log)
    try:
        deadline = time.monotonic() + 60
        while True:
            if proc.poll() is not None:
                pytest.fail(f"ugarl serve exited with {proc.returncode}:\n{srv.log_text()}")
            try:
                if httpx.get(srv.url + "/api/schema", timeout=2).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            if time.monotonic() > deadline:
                pytest.fail(f"ugarl serve did not come up:\n{srv.log_text()}")
            time.sleep(0.2)
        yield srv
    finally:
        proc.terminate()  # SIGTERM: the worker gets its grace period
        try:
            proc.wait(30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(10)


@pytest.fixture(scope="session")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    """The shared server: API + UI + one real training worker."""
    with run_server(tmp_path_factory.mktemp("ugarl-ui"), workers=1) as srv:
        yield srv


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
def page(browser, server: Server) -> Iterator[object]:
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
