"""The static UI: ``/`` is ``frontend/index.html``, ``/static/...`` the ``frontend/`` folder,
``/static/plotly.min.js`` the file shipped in the installed plotly package (no CDN)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

from fastapi import FastAPI
from fastapi.responses import FileResponse, HTMLResponse, PlainTextResponse
from fastapi.staticfiles import StaticFiles
from starlette.types import Receive, Scope, Send

from backend.errors import NotFound

#: Served at ``/`` until ``frontend/index.html`` exists: real data from the API, nothing else.
FALLBACK_PAGE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>ugarl runs</title>
<style>body{font:14px system-ui,sans-serif;margin:2em}table{border-collapse:collapse}
td,th{padding:.25em .75em;border-bottom:1px solid #ddd;text-align:left}</style></head>
<body><h1>ugarl runs</h1><p>The dashboard (frontend/index.html) is not installed;
this page lists the runs from <a href="/api/runs">/api/runs</a>.
API docs: <a href="/docs">/docs</a>.</p>
<table><thead><tr><th>id</th><th>name</th><th>status</th><th>env steps</th>
<th>test success</th></tr></thead><tbody id="runs"></tbody></table>
<script type="module">
const body = document.getElementById("runs");
async function load() {
  const r = await fetch("/api/runs?limit=200");
  const {runs} = await r.json();
  body.replaceChildren(...runs.map((run) => {
    const tr = document.createElement("tr");
    for (const v of [run.id, run.name, run.status, `${run.env_steps} / ${run.total_steps}`,
                     run.latest_test_success ?? ""]) {
      const td = document.createElement("td"); td.textContent = v; tr.append(td);
    }
    return tr;
  }));
}
load();
new EventSource("/api/events").addEventListener("run", load);
</script></body></html>
"""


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
    def index() -> FileResponse | HTMLResponse:
        page = frontend_dir / "index.html"
        # Checked per request: the UI may be installed while the server runs.
        if page.is_file():
            return FileResponse(page, headers={"Cache-Control": "no-cache"})
        return HTMLResponse(FALLBACK_PAGE)

    @app.get("/static/plotly.min.js", include_in_schema=False)
    def plotly() -> FileResponse:
        path = plotly_js()
        if path is None:
            raise NotFound("plotly is not installed")
        return FileResponse(path, media_type="text/javascript")

    # check_dir=False: the folder may appear after start; StaticFiles refuses
    # paths that escape it.
    app.mount("/static", StaticFolder(directory=frontend_dir, check_dir=False), name="static")
