"""``/api/worker``: the protocol of the worker client (claim, heartbeat, results,
checkpoints, finish, release). Every call here needs the worker credential when one is configured,
and every call on a claimed run the lease token of its claim (``X-Ugarl-Lease``)."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query, Request, Response
from fastapi.responses import FileResponse

from backend.api.deps import (
    DatabaseDep,
    HolderDep,
    InstanceDep,
    SessionDep,
    SettingsDep,
    VocabularyDep,
)
from backend.api.openapi import errors
from backend.api.uploads import store_held_upload
from backend.schemas.common import Count, WorkerName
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
from worker.contract.compat import readable_config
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
    responses={
        204: {"description": "Nothing is queued (that this worker can read)."},
        **errors(404, 409, 413, 415),
    },
)
def claim(
    body: ClaimIn,
    session: SessionDep,
    settings: SettingsDep,
    instance: InstanceDep,
    vocabulary: VocabularyDep = None,
) -> Any:
    """Atomically take the oldest queued run (or ``run_id``) with a new lease, or 204.

    With the vocabulary header, only a run the worker can read (``worker.contract.compat``),
    its config as that worker reads it; ``run_id`` of a run it cannot read is a 409.
    """
    claimed = leases.claim(
        session,
        body.worker,
        settings,
        code_version=body.code_version,
        local=instance if body.pool == instance else None,
        run_id=body.run_id,
        placement={"node_id": body.node_id, "node_ip": body.node_ip, "task_id": body.task_id},
        vocabulary=vocabulary,
    )
    if claimed is None:
        return Response(status_code=204)
    run, lease = claimed
    checkpoint = None if run.checkpoint_episode is None else {"episode": run.checkpoint_episode}
    out = run_out(run)
    if vocabulary is not None:
        out["config"] = readable_config(run.config, vocabulary)
    return {"run": out, "checkpoint": checkpoint, "lease": lease}


@router.post(HEARTBEAT_PATH, response_model=HeartbeatOut, responses=errors(404, 409, 413, 415))
def heartbeat(
    body: HeartbeatIn, holder: HolderDep, session: SessionDep, settings: SettingsDep
) -> dict[str, Any]:
    """Extend the lease.

    ``cancelled``: stop and finish as cancelled; ``lost``: stop, don't finish.
    """
    return leases.heartbeat(
        session,
        holder.named(body.worker),
        settings=settings,
        env_steps=body.env_steps,
        episodes=body.episodes,
    )


@router.post(RESULTS_PATH, response_model=ResultsOut, responses=errors(404, 409, 413, 415))
def upload_results(
    body: ResultsIn, holder: HolderDep, session: SessionDep, settings: SettingsDep
) -> dict[str, int]:
    """Idempotent upserts of episode, evaluation and grid records."""
    return results.upload_results(
        session,
        holder.named(body.worker),
        settings=settings,
        episodes=body.episodes,
        evaluations=body.evaluations,
        grids=body.grids,
    )


@router.put(CHECKPOINT_PATH, response_model=CheckpointOut, responses=errors(404, 409, 413))
async def put_checkpoint(
    request: Request,
    holder: HolderDep,
    db: DatabaseDep,
    settings: SettingsDep,
    episode: Annotated[Count, Query(description="The checkpoint covers episodes < episode.")],
    worker: Annotated[
        WorkerName | None, Query(description="Checked against the lease holder.")
    ] = None,
) -> dict[str, Any]:
    """Store the raw body as the run's latest checkpoint (streamed to disk, size-limited)."""
    holder = holder.named(worker)
    return await store_held_upload(
        request, db, holder, data_dir=settings.data_dir, episode=episode, what="checkpoint",
        store=lambda s, up: checkpoints.store_checkpoint(
            s, holder, data_dir=settings.data_dir, episode=episode,
            upload=up.path, size=up.size, sha256=up.sha256,
        ),
    )  # fmt: skip


@router.get(
    CHECKPOINT_PATH,
    response_class=FileResponse,
    responses={200: {"content": {"application/octet-stream": {}}}, **errors(404, 409, 410)},
)
def get_checkpoint(holder: HolderDep, db: DatabaseDep, settings: SettingsDep) -> FileResponse:
    """The latest checkpoint's bytes with ``X-Checkpoint-Episode`` and ``X-Checkpoint-Sha256``.

    404 if there is none; 410 if its file is missing or does not match the size and
    checksum recorded at upload (the run is then failed with an error naming it).
    """
    found = checkpoints.serve_checkpoint(db, holder, data_dir=settings.data_dir)
    headers = {
        CHECKPOINT_EPISODE_HEADER: str(found.episode),
        CHECKPOINT_SHA256_HEADER: found.sha256,
    }
    return FileResponse(found.path, media_type="application/octet-stream", headers=headers)


@router.post(FINISH_PATH, response_model=RunOut, responses=errors(404, 409, 413, 415))
def finish(body: FinishIn, holder: HolderDep, session: SessionDep) -> dict[str, Any]:
    """Record the outcome of a held run (a repeated identical finish is a no-op)."""
    run = leases.finish(
        session,
        holder.named(body.worker),
        status=body.status,
        error=body.error,
        traceback=body.traceback,
    )
    return run_out(run)


@router.post(RELEASE_PATH, response_model=RunOut, responses=errors(404, 409, 413, 415))
def release(body: ReleaseIn, holder: HolderDep, session: SessionDep) -> dict[str, Any]:
    """Give a held run back without finishing it (the worker was told to stop and flushed):
    it is queued again at once and resumes from its last checkpoint."""
    return run_out(leases.release(session, holder.named(body.worker)))
