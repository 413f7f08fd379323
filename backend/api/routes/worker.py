"""``/api/worker``: the protocol of the worker client (claim, heartbeat, results,
checkpoints, finish, release). Every call here needs the worker credential when one is configured,
and every call on a claimed run the lease token of its claim (``X-Ugarl-Lease``)."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query, Request, Response
from fastapi.responses import FileResponse

from backend.api.deps import DatabaseDep, InstanceDep, LeaseDep, SessionDep, SettingsDep
from backend.api.openapi import errors
from backend.api.uploads import store_held_upload
from backend.schemas.common import Count, Int64, WorkerName
from backend.schemas.runs import RunOut, run_out
from backend.schemas.worker import (
    CheckpointOut,
    ClaimIn,
    ClaimOut,
    FinishIn,
    HeartbeatIn,
    HeartbeatOut,
    ReleaseIn,
    ResultsIn,
    ResultsOut,
)
from backend.storage import checkpoints, leases, results
from worker.contract.protocol import (
    CHECKPOINT_PATH,
    CLAIM_PATH,
    FINISH_PATH,
    HEARTBEAT_PATH,
    RELEASE_PATH,
    RESULTS_PATH,
)
from worker.contract.records import CHECKPOINT_EPISODE_HEADER, CHECKPOINT_SHA256_HEADER

router = APIRouter(tags=["worker"])


@router.post(
    CLAIM_PATH,
    response_model=ClaimOut,
    responses={204: {"description": "Nothing is queued."}, **errors(404, 409, 413, 415)},
)
def claim(body: ClaimIn, session: SessionDep, settings: SettingsDep, instance: InstanceDep) -> Any:
    """Atomically take the oldest queued run (or ``run_id``) with a new lease, or 204."""
    local = instance if body.pool == instance else None
    placement = {"node_id": body.node_id, "node_ip": body.node_ip, "task_id": body.task_id}
    claimed = leases.claim(
        session, body.worker, settings, body.code_version, local, body.run_id, placement
    )
    if claimed is None:
        return Response(status_code=204)
    run, lease = claimed
    checkpoint = None if run.checkpoint_episode is None else {"episode": run.checkpoint_episode}
    return {"run": run_out(run), "checkpoint": checkpoint, "lease": lease}


@router.post(HEARTBEAT_PATH, response_model=HeartbeatOut, responses=errors(404, 409, 413, 415))
def heartbeat(
    run_id: Int64,
    body: HeartbeatIn,
    session: SessionDep,
    settings: SettingsDep,
    lease: LeaseDep = None,
) -> dict[str, Any]:
    """Extend the lease.

    ``cancelled``: stop and finish as cancelled; ``lost``: stop, don't finish.
    """
    return leases.heartbeat(
        session, run_id, body.worker, lease, settings, body.env_steps, body.episodes
    )


@router.post(RESULTS_PATH, response_model=ResultsOut, responses=errors(404, 409, 413, 415))
def upload_results(
    run_id: Int64,
    body: ResultsIn,
    session: SessionDep,
    settings: SettingsDep,
    lease: LeaseDep = None,
) -> dict[str, int]:
    """Idempotent upserts of episode, evaluation and grid records."""
    return results.upload_results(
        session, run_id, body.worker, lease, settings, body.episodes, body.evaluations, body.grids
    )


@router.put(CHECKPOINT_PATH, response_model=CheckpointOut, responses=errors(404, 409, 413))
async def put_checkpoint(
    run_id: Int64,
    request: Request,
    db: DatabaseDep,
    settings: SettingsDep,
    episode: Annotated[Count, Query(description="The checkpoint covers episodes < episode.")],
    worker: Annotated[
        WorkerName | None, Query(description="Checked against the lease holder.")
    ] = None,
    lease: LeaseDep = None,
) -> dict[str, Any]:
    """Store the raw body as the run's latest checkpoint (streamed to disk, size-limited)."""
    return await store_held_upload(
        request, db, settings, run_id, worker, lease, episode, "checkpoint",
        lambda s, up: checkpoints.store_checkpoint(
            s, settings.data_dir, run_id, worker, lease, episode, up.path, up.size, up.sha256
        ),
    )  # fmt: skip


@router.get(
    CHECKPOINT_PATH,
    response_class=FileResponse,
    responses={200: {"content": {"application/octet-stream": {}}}, **errors(404, 409, 410)},
)
def get_checkpoint(
    run_id: Int64, db: DatabaseDep, settings: SettingsDep, lease: LeaseDep = None
) -> FileResponse:
    """The latest checkpoint's bytes with ``X-Checkpoint-Episode`` and ``X-Checkpoint-Sha256``.

    404 if there is none; 410 if its file is missing or does not match the size and
    checksum recorded at upload (the run is then failed with an error naming it).
    """
    with db.read() as s:  # hashing a large file must not hold the write lock
        found = checkpoints.checkpoint_file(s, settings.data_dir, run_id, lease)
        if not isinstance(found, str):
            path, run = found
            headers = {
                CHECKPOINT_EPISODE_HEADER: str(run.checkpoint_episode),
                CHECKPOINT_SHA256_HEADER: run.checkpoint_sha256 or "",
            }
    if isinstance(found, str):
        with db.write() as s:
            raise checkpoints.fail_for_checkpoint(s, run_id, lease, found)
    return FileResponse(path, media_type="application/octet-stream", headers=headers)


@router.post(FINISH_PATH, response_model=RunOut, responses=errors(404, 409, 413, 415))
def finish(
    run_id: Int64, body: FinishIn, session: SessionDep, lease: LeaseDep = None
) -> dict[str, Any]:
    """Record the outcome of a held run (a repeated identical finish is a no-op)."""
    run = leases.finish(
        session, run_id, body.worker, lease, body.status, body.error, body.traceback
    )
    return run_out(run)


@router.post(RELEASE_PATH, response_model=RunOut, responses=errors(404, 409, 413, 415))
def release(
    run_id: Int64, body: ReleaseIn, session: SessionDep, lease: LeaseDep = None
) -> dict[str, Any]:
    """Give a held run back without finishing it (the worker was told to stop and flushed):
    it is queued again at once and resumes from its last checkpoint."""
    return run_out(leases.release(session, run_id, body.worker, lease))
