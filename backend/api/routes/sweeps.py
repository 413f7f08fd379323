"""Sweeps: a base config times a grid over any config fields."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Response
from sqlalchemy.orm import Session

from backend.api.deps import BroadcasterDep, CodeVersionDep, DatabaseDep, SessionDep, SettingsDep
from backend.api.heavy import HeavyReadsDep, stream
from backend.api.openapi import CSV_OK, errors
from backend.api.reads import LightReadsDep
from backend.api.responses import CSV, csv_headers
from backend.schemas.common import Int64
from backend.schemas.runs import RunsOut, run_out
from backend.schemas.sweeps import (
    SweepCreate,
    SweepCreated,
    SweepDetail,
    SweepList,
    SweepPreview,
    sweep_out,
)
from backend.settings import Settings
from backend.storage import export, sweeps
from backend.validation import expand_grid, parse_grid
from worker.contract.naming import run_name
from worker.contract.statuses import RUN_STATUSES

router = APIRouter(tags=["sweeps"])


def _plan(
    body: SweepCreate, settings: Settings
) -> tuple[dict[str, list[Any]], list[tuple[dict[str, Any], str]]]:
    """The parsed grid and one (validated config, run name) per combination."""
    grid = parse_grid(body.grid)
    combos = expand_grid(body.base, grid, settings.max_sweep_runs)
    return grid, [(cfg, run_name(cfg, point, body.name)) for cfg, point in combos]


@router.post("/sweeps/preview", response_model=SweepPreview, responses=errors(413, 415))
def preview_sweep(body: SweepCreate, settings: SettingsDep) -> dict[str, Any]:
    """Validate every combination like ``POST /sweeps`` would, and list them; stores nothing."""
    grid, items = _plan(body, settings)
    return {"count": len(items), "grid": grid, "names": [name for _, name in items]}


@router.post("/sweeps", status_code=201, response_model=SweepCreated, responses=errors(413, 415))
def create_sweep(
    body: SweepCreate, session: SessionDep, settings: SettingsDep, code_version: CodeVersionDep
) -> dict[str, Any]:
    """Queue one run per grid combination (all validated before anything is stored)."""
    grid, items = _plan(body, settings)
    sweep, created = sweeps.create_sweep(
        session,
        name=body.name,
        tags=body.tags,
        base=body.base,
        grid=grid,
        items=items,
        code_version=code_version,
    )
    counts: dict[str, int] = {**{s: 0 for s in RUN_STATUSES}, "queued": len(created)}
    return {"sweep": sweep_out(sweep, counts), "runs": [run_out(r) for r in created]}


@router.get("/sweeps", response_model=SweepList)
async def list_sweeps(reads: LightReadsDep) -> Response:
    """Every sweep, newest first, with run counts per status."""

    def read(session: Session) -> dict[str, Any]:
        found = sweeps.list_sweeps(session)
        counts = sweeps.status_counts(session, [s.id for s in found])
        return {"sweeps": [sweep_out(s, counts[s.id]) for s in found]}

    return await reads.answer(("sweeps",), read)


@router.get("/sweeps/{sweep_id}", response_model=SweepDetail, responses=errors(404))
async def get_sweep(sweep_id: Int64, reads: LightReadsDep) -> Response:
    """The sweep with its runs (oldest first) and status counts."""

    def read(session: Session) -> dict[str, Any]:
        sweep = sweeps.get_sweep(session, sweep_id)
        counts = sweeps.status_counts(session, [sweep_id])[sweep_id]
        runs = sweeps.sweep_runs(session, sweep_id)
        return {**sweep_out(sweep, counts), "runs": [run_out(r) for r in runs]}

    return await reads.answer(("sweep", sweep_id), read)


@router.post("/sweeps/{sweep_id}/cancel", response_model=RunsOut, responses=errors(404, 413, 415))
def cancel_sweep(sweep_id: Int64, session: SessionDep) -> dict[str, Any]:
    """Cancel every queued or running run of the sweep."""
    return {"runs": [run_out(r) for r in sweeps.cancel_sweep(session, sweep_id)]}


@router.delete(
    "/sweeps/{sweep_id}",
    status_code=204,
    response_class=Response,
    responses=errors(404, 409, 413, 415),
)
def delete_sweep(
    sweep_id: Int64, session: SessionDep, settings: SettingsDep, events: BroadcasterDep
) -> Response:
    """Delete the sweep and all its runs (409 while one runs; cancel first)."""
    for rid in sweeps.delete_sweep(session, sweep_id, settings.data_dir):
        events.publish("run_deleted", {"id": rid})
    return Response(status_code=204)


@router.get(
    "/sweeps/{sweep_id}/metrics.csv", response_class=Response, responses={**CSV_OK, **errors(404)}
)
async def sweep_metrics_csv(
    sweep_id: Int64,
    db: DatabaseDep,
    reads: HeavyReadsDep,
    light: LightReadsDep,
    kind: export.Kind = "episodes",
) -> Response:
    """Every run's rows, prefixed with run id, name, seed and the grid's fields (streamed)."""
    return await stream(
        reads,
        lambda: export.sweep_csv_pages(db.read, sweep_id, kind),
        CSV,
        csv_headers(f"sweep-{sweep_id}-{kind}.csv"),
        cache=light,
    )
