"""The ``/api`` router tree."""

from __future__ import annotations

from fastapi import APIRouter

from backend.api.openapi import BOUNDARY
from backend.api.routes import (
    bnn,
    compare,
    events,
    recordings,
    runs,
    schema,
    studies,
    sweeps,
    worker,
)

#: Every route also declares what the boundary may answer (backend/api/openapi.py).
api_router = APIRouter(responses=BOUNDARY)
api_router.include_router(schema.router)
api_router.include_router(runs.router)
api_router.include_router(sweeps.router)
api_router.include_router(studies.router)
api_router.include_router(compare.router)
api_router.include_router(events.router)
api_router.include_router(worker.router)
api_router.include_router(recordings.router)
api_router.include_router(bnn.router)
