"""``/api/bnn/moons``: train the paper's Fig. 2 (GP and five BNNs on the Moon data).

One job at a time per server (409 while one runs), its cost bounded by ``MoonsConfig``'s
caps and a timeout (``backend/bnn_jobs.py``); the page polls ``GET`` for progress and then
reads the figure data.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, HTTPException, Request

from backend.api.openapi import errors
from backend.bnn_jobs import JobBusy, jobs_of
from backend.schemas.bnn import MoonsJobOut, MoonsResultOut, MoonsStateOut
from worker.contract.bnn import MoonsConfig

router = APIRouter(prefix="/bnn", tags=["bnn"])


@router.post("/moons", status_code=201, response_model=MoonsJobOut, responses=errors(409, 413, 415))
def start(cfg: MoonsConfig, request: Request) -> dict[str, Any]:
    """Start a Fig. 2 job; 409 while another one runs."""
    try:
        return jobs_of(request.app.state).start(cfg)
    except JobBusy as e:
        raise HTTPException(status_code=409, detail=str(e)) from None


@router.get("/moons", response_model=MoonsStateOut)
async def state(request: Request) -> dict[str, Any]:
    """The latest job's status and per-model progress."""
    return {"job": jobs_of(request.app.state).state()}


@router.get("/moons/result", response_model=MoonsResultOut, responses=errors(404))
async def result(request: Request) -> dict[str, Any]:
    """The latest succeeded job's figure data; 404 before one succeeded."""
    res = jobs_of(request.app.state).result()
    if res is None:
        raise HTTPException(status_code=404, detail="no Fig. 2 job has succeeded yet")
    return {"result": res}


@router.post("/moons/cancel", response_model=MoonsStateOut, responses=errors(409, 413, 415))
def cancel(request: Request) -> dict[str, Any]:
    """Kill the running job; 409 when none runs."""
    jobs = jobs_of(request.app.state)
    if not jobs.cancel():
        raise HTTPException(status_code=409, detail="no Fig. 2 job is running")
    return {"job": jobs.state()}
