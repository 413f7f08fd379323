"""Rerun recordings: uploaded by workers with their checkpoints, opened from the run page."""

from __future__ import annotations

from typing import Annotated, Any
from urllib.parse import quote, urlsplit

from fastapi import APIRouter, Query, Request
from fastapi.responses import FileResponse

from backend.api.deps import DatabaseDep, HolderDep, SettingsDep
from backend.api.openapi import errors
from backend.api.uploads import store_held_upload
from backend.schemas.common import Count, Int64, WorkerName
from backend.schemas.recordings import RecordingOut, ViewerOut
from backend.signing import signed_query
from backend.storage import recordings
from backend.storage.common import require_run
from backend.viewer import RerunViewer
from worker.contract.protocol import RECORDING_PATH

router = APIRouter(tags=["recordings"])
RRD = "application/vnd.rerun.rrd"


@router.put(RECORDING_PATH, response_model=RecordingOut, responses=errors(404, 409, 413))
async def put_recording(
    request: Request,
    holder: HolderDep,
    db: DatabaseDep,
    settings: SettingsDep,
    episode: Annotated[Count, Query(description="The recording covers episodes < episode.")],
    worker: Annotated[
        WorkerName | None, Query(description="Checked against the lease holder.")
    ] = None,
) -> dict[str, Any]:
    """Store the body as the recording of episodes < ``episode`` (lease holder only)."""
    holder = holder.named(worker)
    return await store_held_upload(
        request, db, holder, data_dir=settings.data_dir, episode=episode, what="recording",
        store=lambda s, up: recordings.store_recording(
            s, holder, data_dir=settings.data_dir, episode=episode, upload=up.path
        ),
    )  # fmt: skip


@router.get(
    RECORDING_PATH,
    response_class=FileResponse,
    responses={200: {"content": {RRD: {}}}, **errors(404, 409)},
)
def get_resume_recording(holder: HolderDep, db: DatabaseDep, settings: SettingsDep) -> FileResponse:
    """The version a resumed run continues (it matches the checkpoint); 404 if none."""
    with db.read() as session:  # closed before the file is sent (a slow reader holds no connection)
        path, episode = recordings.resume_recording(session, holder, data_dir=settings.data_dir)
    return FileResponse(path, media_type=RRD, headers={"X-Recording-Episode": str(episode)})


def viewer_origins(request: Request, viewer: RerunViewer) -> set[str]:
    """Origins of the viewer as a browser reaches it: this request's host, viewer's port."""
    if viewer.port is None:
        return set()
    host = urlsplit(f"//{request.headers.get('host', '')}").hostname or "127.0.0.1"
    names = {host, "127.0.0.1", "localhost", "[::1]"}
    return {
        f"http://{'[' + h + ']' if ':' in h and not h.startswith('[') else h}:{viewer.port}"
        for h in names
    }


@router.get(
    "/runs/{run_id}/recording.rrd",
    response_class=FileResponse,
    responses={200: {"content": {RRD: {}}}, **errors(404)},
)
def get_recording(
    run_id: Int64, request: Request, db: DatabaseDep, settings: SettingsDep
) -> FileResponse:
    """The newest version of the run's recording (``rerun FILE`` opens it).

    Readable by the Rerun viewer served from this machine (CORS for its origin only).
    """
    with db.read() as session:
        require_run(session, run_id)
    path, episode = recordings.latest_recording(settings.data_dir, run_id)
    headers = {"X-Recording-Episode": str(episode), "Vary": "Origin"}
    origin = request.headers.get("origin")
    if origin is not None and origin in viewer_origins(request, request.app.state.viewer):
        headers["Access-Control-Allow-Origin"] = origin
        headers["Access-Control-Expose-Headers"] = "X-Recording-Episode"
    return FileResponse(path, media_type=RRD, filename=f"run-{run_id}.rrd", headers=headers)


@router.post("/runs/{run_id}/viewer", response_model=ViewerOut, responses=errors(404, 413, 415))
def open_viewer(
    run_id: Int64, request: Request, db: DatabaseDep, settings: SettingsDep
) -> dict[str, Any]:
    """Start the Rerun web viewer if needed and say where the run's recording opens."""
    with db.read() as session:
        require_run(session, run_id)
    _, episode = recordings.latest_recording(settings.data_dir, run_id)
    viewer: RerunViewer = request.app.state.viewer
    port = viewer.ensure()
    base = str(request.base_url).rstrip("/")
    download = f"/api/runs/{run_id}/recording.rrd"
    recording = base + download
    if settings.token is not None:
        recording += "?" + signed_query(settings.token, run_id)
    host = urlsplit(base).hostname or "127.0.0.1"
    origin = f"http://{'[' + host + ']' if ':' in host else host}:{port}"
    return {
        "viewer": origin,
        "url": f"{origin}/?url={quote(recording, safe='')}",
        "recording": recording,
        "download": download,
        "command": f"rerun run-{run_id}.rrd",
        "episode": episode,
    }
