"""``GET /api/compare``: learning curves aggregated across seeds (maths in ``storage.compare``)."""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Query, Response

from backend.api.deps import ReadSessionDep
from backend.api.responses import json_response
from backend.errors import Invalid
from backend.schemas.compare import CompareOut
from backend.storage import compare as curves
from backend.storage.sweeps import sweep_run_ids

router = APIRouter(tags=["compare"])


def _ints(text: str, name: str) -> list[int]:
    try:
        return [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise Invalid.at(["query", name], "comma-separated run ids expected") from None


@router.get("/compare", response_model=CompareOut)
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
        run_ids += sweep_run_ids(session, sweep_id)
    fields = None if group_by is None else [f for f in group_by.split(",") if f]
    return json_response(curves.compare(session, run_ids, metric, fields, smooth, band))
