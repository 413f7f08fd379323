"""``GET /api/compare``: learning curves aggregated across seeds (maths in ``backend.compare``)."""

from __future__ import annotations

import json
from typing import Annotated, Literal

from fastapi import APIRouter, Query, Response
from sqlalchemy import select

from backend import compare as maths
from backend.api.deps import ReadSessionDep
from backend.errors import Invalid
from backend.models import Run

router = APIRouter(tags=["compare"])


def _ints(text: str, name: str) -> list[int]:
    try:
        return [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise Invalid.at(["query", name], "comma-separated run ids expected") from None


@router.get("/compare")
def compare(
    session: ReadSessionDep,
    runs: Annotated[str | None, Query(description="Comma-separated run ids.")] = None,
    sweep_id: Annotated[int | None, Query(description="All runs of a sweep.")] = None,
    metric: str = "test_success",
    group_by: Annotated[
        str | None, Query(description="Comma-separated config fields; default: those that differ.")
    ] = None,
    smooth: Annotated[int, Query(ge=0, le=10_000)] = 0,
    band: Literal["ci", "std"] = "ci",
) -> Response:
    """Curves aligned on env steps: mean, std, bootstrap 95% CI per group of config values."""
    run_ids = _ints(runs, "runs") if runs else []
    if sweep_id is not None:
        run_ids += list(
            session.scalars(select(Run.id).where(Run.sweep_id == sweep_id).order_by(Run.id))
        )
    fields = None if group_by is None else [f for f in group_by.split(",") if f]
    result = maths.compare(session, run_ids, metric, fields, smooth, band)
    return Response(json.dumps(result, allow_nan=False), media_type="application/json")
