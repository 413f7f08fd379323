"""The static UI: ``/`` is ``frontend/index.html``, ``/static/...`` the ``frontend/`` folder,
``/static/plotly.min.js`` the file shipped in the installed plotly package (no CDN)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

from fastapi import FastAPI
from fastapi.responses import FileResponse, PlainTextResponse
from fastapi.staticfiles import StaticFiles
from starlette.types import Receive, Scope, Send

from backend.errors import NotFound


def missing_ui_message(frontend_dir: Path) -> str:
    """What ``/`` answers (503) when the dashboard's folder has no ``index.html``."""
    return (
        f"The ugarl dashboard is not installed: {frontend_dir / 'index.html'} does not exist.\n"
        "Set UGARL_FRONTEND_DIR to the frontend/ folder of a ugarl checkout and reload.\n"
        "The API answers under /api (documentation at /docs).\n"
    )


def plotly_js() -> Path | None:
    """``plotly/package_data/plotly.min.js`` of the installed package (without importing it)."""
    spec = importlib.util.find_spec("plotly")
    if spec is None or not spec.submodule_search_locations:
        return None
    path = Path(next(iter(spec.submodule_search_locations))) / "package_data" / "plotly.min.js"
    return path if path.is_file() else None


class StaticFolder(StaticFiles):
    """StaticFiles that answers 404 (not 500) while its folder does not exist."""

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if self.directory is not None and not Path(self.directory).is_dir():
            await PlainTextResponse("Not Found", status_code=404)(scope, receive, send)
            return
        await super().__call__(scope, receive, send)


def mount_ui(app: FastAPI, frontend_dir: Path) -> None:
    """Register ``/``, ``/static/plotly.min.js`` and the ``/static`` folder (in that order)."""

    @app.get("/", include_in_schema=False, response_model=None)
    def index() -> FileResponse | PlainTextResponse:
        page = frontend_dir / "index.html"
        # Checked per request: the UI may be installed while the server runs.
        if page.is_file():
            return FileResponse(page, headers={"Cache-Control": "no-cache"})
        return PlainTextResponse(missing_ui_message(frontend_dir), status_code=503)

    @app.get("/static/plotly.min.js", include_in_schema=False)
    def plotly() -> FileResponse:
        path = plotly_js()
        if path is None:
            raise NotFound("plotly is not installed")
        return FileResponse(path, media_type="text/javascript")

    # check_dir=False: the folder may appear after start; StaticFiles refuses
    # paths that escape it.
    app.mount("/static", StaticFolder(directory=frontend_dir, check_dir=False), name="static")
