"""``GET /api/schema`` (the UI's config form) and ``GET /api/health``."""

from __future__ import annotations

from functools import cache
from typing import Any

from fastapi import APIRouter

from backend.api.deps import CodeVersionDep, SettingsDep
from worker.contract.config import TrainConfig

router = APIRouter(tags=["schema"])


@cache
def _schema() -> dict[str, Any]:
    schema = TrainConfig.model_json_schema()
    schema["defaults"] = TrainConfig().model_dump(mode="json")
    return schema


@router.get("/schema")
def get_schema() -> dict[str, Any]:
    """``TrainConfig``'s JSON schema plus ``defaults`` (every field's default value)."""
    return _schema()


@router.get("/health")
def health(settings: SettingsDep, code_version: CodeVersionDep) -> dict[str, Any]:
    """Liveness, the server's code version and whether a token is required."""
    return {
        "ok": True,
        "code_version": code_version,
        "auth": settings.token is not None,
        "limits": {
            "max_sweep_runs": settings.max_sweep_runs,
            "max_attempts": settings.max_attempts,
            "lease_seconds": settings.lease_seconds,
            "max_json_bytes": settings.max_json_bytes,
            "max_checkpoint_bytes": settings.max_checkpoint_bytes,
        },
    }
