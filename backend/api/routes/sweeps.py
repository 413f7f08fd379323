"""Sweeps: a base config times a grid over any config fields."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Response
from sqlalchemy import select

from backend import crud
from backend.api.deps import (
    BroadcasterDep,
    CodeVersionDep,
    ReadSessionDep,
    SessionDep,
    SettingsDep,
)
from backend.api.routes.runs import Kind, csv_response, metrics_csv
from backend.errors import NotFound
from backend.models import Run, Sweep
from backend.schemas import SweepCreate, run_out, sweep_out
from backend.validation import expand_grid, run_name

router = APIRouter(tags=["sweeps"])


@router.post("/sweeps/preview")
def preview_sweep(body: SweepCreate, settings: SettingsDep) -> dict[str, Any]:
    """Validate every combination like ``POST /sweeps`` would, and count them."""
    return {"count": len(expand_grid(body.base, body.grid, settings.max_sweep_runs))}


@router.post("/sweeps", status_code=201)
def create_sweep(
    body: SweepCreate, session: SessionDep, settings: SettingsDep, code_version: CodeVersionDep
) -> dict[str, Any]:
    """Queue one run per grid combination (all validated before anything is stored)."""
    combos = expand_grid(body.base, body.grid, settings.max_sweep_runs)
    sweep = Sweep(name=body.name, tags=list(body.tags), base=body.base, grid=body.grid)
    items = [(cfg, run_name(cfg, point, body.name)) for cfg, point in combos]
    runs = crud.create_runs(session, items, body.tags, code_version, sweep=sweep)
    counts = {"queued": len(runs)}
    return {"sweep": sweep_out(sweep, counts), "runs": [run_out(r) for r in runs]}


@router.get("/sweeps")
def list_sweeps(session: ReadSessionDep) -> dict[str, Any]:
    """Every sweep, newest first, with run counts per status."""
    sweeps = session.scalars(select(Sweep).order_by(Sweep.id.desc())).all()
    counts = crud.status_counts(session, [s.id for s in sweeps])
    return {"sweeps": [sweep_out(s, counts[s.id]) for s in sweeps]}


@router.get("/sweeps/{sweep_id}")
def get_sweep(sweep_id: int, session: ReadSessionDep) -> dict[str, Any]:
    """The sweep with its runs (oldest first) and status counts."""
    sweep = session.get(Sweep, sweep_id)
    if sweep is None:
        raise NotFound(f"sweep {sweep_id} not found")
    runs = session.scalars(select(Run).where(Run.sweep_id == sweep_id).order_by(Run.id)).all()
    counts = crud.status_counts(session, [sweep_id])[sweep_id]
    return {**sweep_out(sweep, counts), "runs": [run_out(r) for r in runs]}


@router.post("/sweeps/{sweep_id}/cancel")
def cancel_sweep(sweep_id: int, session: SessionDep) -> dict[str, Any]:
    """Cancel every queued or running run of the sweep."""
    return {"runs": [run_out(r) for r in crud.cancel_sweep(session, sweep_id)]}


@router.delete("/sweeps/{sweep_id}", status_code=204)
def delete_sweep(
    sweep_id: int, session: SessionDep, settings: SettingsDep, events: BroadcasterDep
) -> Response:
    """Delete the sweep and all its runs (409 while one runs; cancel first)."""
    for rid in crud.delete_sweep(session, sweep_id, settings.data_dir):
        events.publish("run_deleted", {"id": rid})
    return Response(status_code=204)


@router.get("/sweeps/{sweep_id}/metrics.csv")
def sweep_metrics_csv(sweep_id: int, session: ReadSessionDep, kind: Kind = "episodes") -> Response:
    """Every run's rows, prefixed with run id, name, seed and the grid's fields."""
    sweep = session.get(Sweep, sweep_id)
    if sweep is None:
        raise NotFound(f"sweep {sweep_id} not found")
    runs = session.scalars(select(Run).where(Run.sweep_id == sweep_id).order_by(Run.id)).all()
    fields = [k for k in sweep.grid if k != "seed"]
    prefix = {
        r.id: {
            "run_id": r.id,
            "run_name": r.name,
            "seed": r.seed,
            **{k: r.config.get(k) for k in fields},
        }
        for r in runs
    }
    text = metrics_csv(session, [r.id for r in runs], kind, prefix)
    return csv_response(text, f"sweep-{sweep_id}-{kind}.csv")
