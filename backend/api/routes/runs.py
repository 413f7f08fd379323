"""Runs: create (one per seed), list/filter, cancel, retry, delete, metrics, grids, CSV."""

from __future__ import annotations

import base64
import csv
import io
import json
from typing import Annotated, Any, Literal

import numpy as np
from fastapi import APIRouter, Query, Response
from sqlalchemy import select
from sqlalchemy.orm import Session

from backend import crud
from backend.api.deps import (
    BroadcasterDep,
    CodeVersionDep,
    ReadSessionDep,
    SessionDep,
    SettingsDep,
)
from backend.db import raw_rows
from backend.errors import Invalid, NotFound
from backend.models import RUN_STATUSES, Grid, Run
from backend.schemas import RunCreate, run_out
from backend.validation import run_name, validate_config

router = APIRouter(tags=["runs"])


@router.post("/runs", status_code=201)
def create_runs(
    body: RunCreate, session: SessionDep, settings: SettingsDep, code_version: CodeVersionDep
) -> dict[str, Any]:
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
    runs = crud.create_runs(session, items, body.tags, code_version)
    return {"runs": [run_out(r) for r in runs]}


@router.get("/runs")
def list_runs(
    session: ReadSessionDep,
    status: Annotated[str | None, Query(description="Comma-separated statuses.")] = None,
    task: str | None = None,
    critic: str | None = None,
    sweep_id: int | None = None,
    tag: str | None = None,
    q: Annotated[str | None, Query(max_length=200, description="Substring of the name.")] = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 50,
    offset: Annotated[int, Query(ge=0)] = 0,
) -> dict[str, Any]:
    """Runs matching every filter, newest first, with the total count for paging."""
    statuses = [s for s in (status or "").split(",") if s]
    for s in statuses:
        if s not in RUN_STATUSES:
            raise Invalid.at(
                ["query", "status"], f"unknown status {s!r}; one of {', '.join(RUN_STATUSES)}"
            )
    runs, total = crud.list_runs(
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
    return {"runs": [run_out(r) for r in runs], "total": total}


@router.get("/runs/{run_id}")
def get_run(run_id: int, session: ReadSessionDep) -> dict[str, Any]:
    return run_out(crud.get_run(session, run_id))


@router.post("/runs/{run_id}/cancel")
def cancel_run(run_id: int, session: SessionDep) -> dict[str, Any]:
    """Queued: cancelled at once. Running: the worker is told at its next heartbeat."""
    return run_out(crud.cancel_run(session, run_id))


@router.post("/runs/{run_id}/retry")
def retry_run(run_id: int, session: SessionDep) -> dict[str, Any]:
    """Failed or cancelled -> queued; resumes from the last checkpoint."""
    return run_out(crud.retry_run(session, run_id))


@router.delete("/runs/{run_id}", status_code=204)
def delete_run(
    run_id: int, session: SessionDep, settings: SettingsDep, events: BroadcasterDep
) -> Response:
    """Delete a run with its rows and checkpoints (409 while running; cancel first)."""
    crud.delete_run(session, run_id, settings.data_dir)
    events.publish("run_deleted", {"id": run_id})
    return Response(status_code=204)


def _require_run(session: Session, run_id: int) -> None:
    if session.scalar(select(Run.id).where(Run.id == run_id)) is None:
        raise NotFound(f"run {run_id} not found")


@router.get("/runs/{run_id}/metrics")
def get_metrics(
    run_id: int, session: ReadSessionDep, since: Annotated[int, Query(ge=0)] = 0
) -> Response:
    """Episode and evaluation rows with ``episode >= since``, in order.

    The stored JSON rows are concatenated as they are: 10,000 episodes cost
    one indexed range scan and a string join.
    """
    _require_run(session, run_id)
    episodes = raw_rows(
        session,
        "SELECT data FROM episode_metrics WHERE run_id = ? AND episode >= ? ORDER BY episode",
        (run_id, since),
    )
    evaluations = raw_rows(
        session,
        "SELECT data FROM eval_metrics WHERE run_id = ? AND episode >= ? ORDER BY epoch",
        (run_id, since),
    )
    body = (
        '{"episodes":['
        + ",".join(r[0] for r in episodes)
        + '],"evaluations":['
        + ",".join(r[0] for r in evaluations)
        + "]}"
    )
    return Response(body, media_type="application/json")


def _csv_rows(rows: list[tuple[int, str]], prefix: dict[int, dict[str, Any]]) -> str:
    """CSV with the union of the records' keys (lists as JSON), after ``prefix`` columns."""
    records = [(rid, json.loads(data)) for rid, data in rows]
    keys: dict[str, None] = {}
    for rid, _ in records:
        keys.update(dict.fromkeys(prefix.get(rid, {})))
    for _, rec in records:
        keys.update(dict.fromkeys(rec))
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(keys)
    for rid, rec in records:
        row = {**prefix.get(rid, {}), **rec}
        writer.writerow(
            ""
            if row.get(k) is None
            else json.dumps(row[k])
            if isinstance(row[k], list | dict)
            else row[k]
            for k in keys
        )
    return out.getvalue()


Kind = Literal["episodes", "evaluations"]


def metrics_csv(
    session: Session, run_ids: list[int], kind: Kind, prefix: dict[int, dict[str, Any]]
) -> str:
    if not run_ids:
        return _csv_rows([], prefix)
    table, order = (
        ("episode_metrics", "episode") if kind == "episodes" else ("eval_metrics", "epoch")
    )
    marks = ",".join("?" * len(run_ids))
    rows = raw_rows(
        session,
        f"SELECT run_id, data FROM {table} WHERE run_id IN ({marks}) ORDER BY run_id, {order}",
        tuple(run_ids),
    )
    return _csv_rows(rows, prefix)


def csv_response(text: str, filename: str) -> Response:
    return Response(
        text,
        media_type="text/csv",
        headers={"Content-Disposition": f'attachment; filename="{filename}"'},
    )


@router.get("/runs/{run_id}/metrics.csv")
def get_metrics_csv(run_id: int, session: ReadSessionDep, kind: Kind = "episodes") -> Response:
    """One run's episode (or ``kind=evaluations``) rows as CSV."""
    _require_run(session, run_id)
    return csv_response(metrics_csv(session, [run_id], kind, {}), f"run-{run_id}-{kind}.csv")


# --- grids ------------------------------------------------------------------------

GridEncoding = Literal["list", "b64"]


def grid_json(g: Grid, encoding: GridEncoding) -> str:
    """The grid record of ``worker/reporting.py`` as JSON: values [rows][cols], rows along y."""
    meta: dict[str, Any] = {
        "episode": g.episode,
        "shape": [g.rows, g.cols],
        "extent": g.extent,
        **g.markers,
    }
    if encoding == "b64":
        meta["values_b64"] = base64.b64encode(g.values).decode("ascii")
        return json.dumps(meta)
    # Splice the pre-encoded values into the object (meta is never empty).
    return json.dumps(meta)[:-1] + ',"values":' + _float32_json(g.values, g.rows, g.cols) + "}"


def _float32_json(values: bytes, rows: int, cols: int) -> str:
    # numpy's float32 -> str gives the shortest repr that round-trips float32
    # ("0.1", not 0.10000000149011612): half the bytes of json.dumps.
    text = np.frombuffer(values, dtype="<f4").reshape(rows, cols).astype(str)
    text[(text == "nan") | (text == "inf") | (text == "-inf")] = "null"
    return "[" + ",".join("[" + ",".join(row) + "]" for row in text.tolist()) + "]"


@router.get("/runs/{run_id}/grids")
def list_grids(
    run_id: int,
    session: ReadSessionDep,
    full: bool = False,
    since: Annotated[int, Query(ge=0)] = 0,
    encoding: GridEncoding = "list",
) -> Response:
    """Grid index (episode, shape); ``full=1``: every grid record at once (UI cache)."""
    _require_run(session, run_id)
    if not full:
        rows = session.execute(
            select(Grid.episode, Grid.rows, Grid.cols)
            .where(Grid.run_id == run_id, Grid.episode >= since)
            .order_by(Grid.episode)
        ).all()
        return Response(
            json.dumps({"grids": [{"episode": e, "shape": [r, c]} for e, r, c in rows]}),
            media_type="application/json",
        )
    records = session.scalars(
        select(Grid).where(Grid.run_id == run_id, Grid.episode >= since).order_by(Grid.episode)
    ).all()
    body = '{"grids":[' + ",".join(grid_json(g, encoding) for g in records) + "]}"
    return Response(body, media_type="application/json")


@router.get("/runs/{run_id}/grids/{episode}")
def get_grid(
    run_id: int, episode: int, session: ReadSessionDep, encoding: GridEncoding = "list"
) -> Response:
    """One grid record."""
    grid = session.get(Grid, (run_id, episode))
    if grid is None:
        raise NotFound(f"run {run_id} has no grid at episode {episode}")
    return Response(grid_json(grid, encoding), media_type="application/json")
