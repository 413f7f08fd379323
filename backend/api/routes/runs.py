"""Runs: create (one per seed), list/filter, cancel, retry, continue, delete, metrics, grids,
CSV."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query, Response
from sqlalchemy.orm import Session

from backend.api.deps import BroadcasterDep, CodeVersionDep, DatabaseDep, SessionDep, SettingsDep
from backend.api.heavy import HeavyReadsDep, stream
from backend.api.openapi import CSV_OK, errors
from backend.api.reads import LightReadsDep
from backend.api.responses import CSV, csv_headers
from backend.errors import Invalid
from backend.schemas.common import Count, Int64, Text
from backend.schemas.runs import (
    ContinueIn,
    GridOut,
    GridsOut,
    MetricsOut,
    RetryIn,
    RunCreate,
    RunOut,
    RunPage,
    RunPatch,
    RunsOut,
    run_out,
)
from backend.storage import export, results, runs
from backend.storage.common import get_run as load_run
from backend.storage.common import require_run
from backend.validation import validate_config
from worker.contract.naming import run_name
from worker.contract.statuses import RUN_STATUSES

router = APIRouter(tags=["runs"])


@router.post("/runs", status_code=201, response_model=RunsOut, responses=errors(413, 415))
def create_runs(
    body: RunCreate, session: SessionDep, settings: SettingsDep, code_version: CodeVersionDep
) -> dict[str, object]:
    """Queue one run per seed (``config.seed`` is overridden by each seed)."""
    base = body.config.model_dump(mode="json")
    seeds = body.seeds if body.seeds is not None else [base["seed"]]
    if len(seeds) > settings.max_sweep_runs:
        raise Invalid.at(
            ["body", "seeds"],
            f"{len(seeds)} seeds; the limit is max_sweep_runs={settings.max_sweep_runs}",
        )
    if len(set(seeds)) != len(seeds):
        raise Invalid.at(["body", "seeds"], "duplicate seeds")
    items = []
    for seed in seeds:
        cfg = validate_config({**base, "seed": seed})
        if body.name is None:
            name = run_name(cfg)
        else:
            name = body.name if len(seeds) == 1 else f"{body.name}/s{seed}"
        items.append((cfg, name))
    created = runs.create_runs(session, items, body.tags, code_version)
    return {"runs": [run_out(r) for r in created]}


@router.get("/runs", response_model=RunPage)
async def list_runs(
    reads: LightReadsDep,
    status: Annotated[Text | None, Query(description="Comma-separated statuses.")] = None,
    task: Text | None = None,
    critic: Text | None = None,
    sweep_id: Int64 | None = None,
    tag: Text | None = None,
    q: Annotated[Text | None, Query(max_length=200, description="Substring of the name.")] = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 50,
    offset: Annotated[Count, Query()] = 0,
) -> Response:
    """Runs matching every filter, newest first, with the total count for paging."""
    statuses = [s for s in (status or "").split(",") if s]
    for s in statuses:
        if s not in RUN_STATUSES:
            raise Invalid.at(
                ["query", "status"], f"unknown status {s!r}; one of {', '.join(RUN_STATUSES)}"
            )

    def read(session: Session) -> dict[str, object]:
        found, total = runs.list_runs(
            session,
            status=statuses,
            task=task,
            critic=critic,
            sweep_id=sweep_id,
            tag=tag,
            q=q,
            limit=limit,
            offset=offset,
        )
        return {"runs": [run_out(r) for r in found], "total": total}

    key = ("runs", tuple(statuses), task, critic, sweep_id, tag, q, limit, offset)
    return await reads.answer(key, read)


@router.get("/runs/{run_id}", response_model=RunOut, responses=errors(404))
async def get_run(run_id: Int64, reads: LightReadsDep) -> Response:
    return await reads.answer(("run", run_id), lambda s: run_out(load_run(s, run_id)), run_id)


@router.patch("/runs/{run_id}", response_model=RunOut, responses=errors(404, 413, 415))
def patch_run(run_id: Int64, body: RunPatch, session: SessionDep) -> dict[str, object]:
    """Rename or retag a run; fields left out stay as they are."""
    return run_out(runs.update_run(session, run_id, body.name, body.tags))


@router.post("/runs/{run_id}/cancel", response_model=RunOut, responses=errors(404, 409, 413, 415))
def cancel_run(run_id: Int64, session: SessionDep) -> dict[str, object]:
    """Queued: cancelled at once. Running: the worker is told at its next heartbeat."""
    return run_out(runs.cancel_run(session, run_id))


@router.post("/runs/{run_id}/retry", response_model=RunOut, responses=errors(404, 409, 413, 415))
def retry_run(
    run_id: Int64, session: SessionDep, settings: SettingsDep, body: RetryIn | None = None
) -> dict[str, object]:
    """Failed or cancelled -> queued: ``{"from": "checkpoint"}`` (the default, also without
    a body) resumes from the stored checkpoint, ``{"from": "scratch"}`` starts over."""
    start = body.start if body is not None else "checkpoint"
    return run_out(runs.retry_run(session, run_id, settings.data_dir, start))


@router.post(
    "/runs/{run_id}/continue",
    status_code=201,
    response_model=RunOut,
    responses=errors(404, 409, 413, 415),
)
def continue_run(
    run_id: Int64,
    body: ContinueIn,
    session: SessionDep,
    settings: SettingsDep,
    code_version: CodeVersionDep,
) -> dict[str, object]:
    """A new run that trains on from a succeeded run's final checkpoint to ``steps``.

    Only the budget changes, so the new run's rows equal those of one trained to
    ``steps`` from the start; the source run is left as it is.
    """
    src = load_run(session, run_id)
    cfg = validate_config({**src.config, "steps": body.steps}, prefix=("body",))
    run = runs.continue_run(
        session,
        run_id,
        config=cfg,
        name=body.name,
        tags=body.tags,
        data_dir=settings.data_dir,
        code_version=code_version,
    )
    return run_out(run)


@router.delete(
    "/runs/{run_id}", status_code=204, response_class=Response, responses=errors(404, 409, 413, 415)
)
def delete_run(
    run_id: Int64, session: SessionDep, settings: SettingsDep, events: BroadcasterDep
) -> Response:
    """Delete a run with its rows and checkpoints (409 while running; cancel first)."""
    runs.delete_run(session, run_id, settings.data_dir)
    events.publish("run_deleted", {"id": run_id})
    return Response(status_code=204)


@router.get("/runs/{run_id}/metrics", response_model=MetricsOut, responses=errors(404))
async def get_metrics(
    run_id: Int64,
    db: DatabaseDep,
    reads: HeavyReadsDep,
    light: LightReadsDep,
    since: Annotated[Count, Query()] = 0,
) -> Response:
    """Episode and evaluation rows with ``episode >= since``, in order, as stored (streamed)."""

    def pages() -> results.Pages:
        with db.read() as s:
            require_run(s, run_id)
        return results.metrics_pages(db.read, run_id, since)

    return await stream(reads, pages, "application/json", cache=light, run=run_id)


@router.get(
    "/runs/{run_id}/metrics.csv", response_class=Response, responses={**CSV_OK, **errors(404)}
)
async def get_metrics_csv(
    run_id: Int64,
    db: DatabaseDep,
    reads: HeavyReadsDep,
    light: LightReadsDep,
    kind: export.Kind = "episodes",
) -> Response:
    """One run's episode (or ``kind=evaluations``) rows as CSV (streamed)."""
    return await stream(
        reads,
        lambda: export.run_csv_pages(db.read, run_id, kind),
        CSV,
        csv_headers(f"run-{run_id}-{kind}.csv"),
        cache=light,
        run=run_id,
    )


@router.get("/runs/{run_id}/grids", response_model=GridsOut, responses=errors(404))
async def list_grids(
    run_id: Int64,
    db: DatabaseDep,
    reads: HeavyReadsDep,
    light: LightReadsDep,
    full: bool = False,
    since: Annotated[Count, Query()] = 0,
    encoding: results.GridEncoding = "list",
) -> Response:
    """Grid index (episode, shape); ``full=1``: every grid record (UI cache, streamed)."""
    if not full:

        def index(s: Session) -> dict[str, object]:
            require_run(s, run_id)  # small: one indexed scan of three integer columns
            return {"grids": results.grid_index(s, run_id, since)}

        return await light.answer(("grids", run_id, since), index, run_id)

    def pages() -> results.Pages:
        with db.read() as s:
            require_run(s, run_id)
        return results.grids_pages(db.read, run_id, since, encoding)

    return await stream(reads, pages, "application/json", cache=light, run=run_id)


@router.get("/runs/{run_id}/grids/{episode}", response_model=GridOut, responses=errors(404))
async def get_grid(
    run_id: Int64, episode: Int64, reads: LightReadsDep, encoding: results.GridEncoding = "list"
) -> Response:
    """One grid record."""
    return await reads.answer(
        ("grid", run_id, episode, encoding),
        lambda s: results.one_grid_json(s, run_id, episode, encoding),
        run_id,
    )
