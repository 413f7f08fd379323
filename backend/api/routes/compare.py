"""``GET /api/compare``: learning curves aggregated across seeds (maths in ``storage.compare``)."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Query, Response

from backend.api.deps import DatabaseDep
from backend.api.heavy import HeavyReadsDep, heavy
from backend.api.openapi import errors
from backend.api.responses import json_response
from backend.errors import Invalid
from backend.schemas.common import INT64_MAX, INT64_MIN, Int64
from backend.schemas.compare import CompareOut
from backend.storage import compare as curves
from backend.storage.sweeps import sweep_run_ids

router = APIRouter(tags=["compare"])


def _ints(text: str, name: str) -> list[int]:
    try:
        ids = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise Invalid.at(["query", name], "comma-separated run ids expected") from None
    for i in ids:
        if not INT64_MIN <= i <= INT64_MAX:
            raise Invalid.at(["query", name], f"run id {i} is not a 64-bit integer")
    return ids


@router.get("/compare", response_model=CompareOut, responses=errors(404))
async def compare(
    db: DatabaseDep,
    reads: HeavyReadsDep,
    runs: Annotated[str | None, Query(description="Comma-separated run ids.")] = None,
    sweep_id: Annotated[Int64 | None, Query(description="All runs of a sweep.")] = None,
    metric: str = "test_success",
    group_by: Annotated[
        str | None, Query(description="Comma-separated config fields; default: those that differ.")
    ] = None,
    smooth: Annotated[int, Query(ge=0, le=10_000)] = 0,
    band: Literal["ci", "std"] = "ci",
) -> Response:
    """Curves aligned on env steps: mean, std, bootstrap 95% CI per group of config values."""
    run_ids = _ints(runs, "runs") if runs else []
    fields = None if group_by is None else [f for f in group_by.split(",") if f]

    def work() -> dict[str, Any]:
        with db.read() as session:
            ids = run_ids + (sweep_run_ids(session, sweep_id) if sweep_id is not None else [])
            return curves.compare(session, ids, metric, fields, smooth, band)

    return json_response(await heavy(reads, work))
