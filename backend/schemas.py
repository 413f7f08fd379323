"""Request and response bodies of the REST API (pydantic), and the run serialiser.

Every request model forbids unknown fields and non-finite floats, so a typo or
a NaN is a 422 naming the field instead of a silently ignored or stored value.
"""

from __future__ import annotations

import math
from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from backend.models import Run, Sweep
from worker.contract.config import MAX_GRID, TrainConfig

STRICT = ConfigDict(extra="forbid", allow_inf_nan=False)


class StrictTrainConfig(TrainConfig):
    """``TrainConfig`` that also rejects NaN and infinities anywhere (JSON allows them)."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True, allow_inf_nan=False)


Tag = Annotated[str, Field(min_length=1, max_length=64)]
Seed = Annotated[int, Field(ge=0, le=2**31 - 1)]
WorkerName = Annotated[str, Field(min_length=1, max_length=200)]
FinishStatus = Literal["succeeded", "failed", "cancelled"]


# --- runs and sweeps ------------------------------------------------------


class RunCreate(BaseModel):
    """``POST /api/runs``: one run per seed (``config.seed`` is overridden by each)."""

    model_config = STRICT

    config: StrictTrainConfig = Field(default_factory=StrictTrainConfig)
    seeds: list[Seed] | None = Field(None, min_length=1)
    tags: list[Tag] = Field(default_factory=list, max_length=32)
    name: str | None = Field(None, min_length=1, max_length=200)


class SweepCreate(BaseModel):
    """``POST /api/sweeps`` and ``/api/sweeps/preview``: the base config times the grid.

    ``base`` and ``grid`` stay raw here: each combination is validated as a whole
    by ``TrainConfig`` (a base value may only be valid together with a grid value).
    """

    model_config = STRICT

    base: dict[str, Any] = Field(default_factory=dict)
    grid: dict[str, list[Any]] = Field(default_factory=dict)
    name: str | None = Field(None, min_length=1, max_length=200)
    tags: list[Tag] = Field(default_factory=list, max_length=32)


# --- worker protocol -----------------------------------------------------


class ClaimIn(BaseModel):
    model_config = STRICT

    worker: WorkerName
    code_version: str | None = Field(
        None, max_length=100, description="The worker's git sha or package version."
    )


class HeartbeatIn(BaseModel):
    model_config = STRICT

    worker: WorkerName
    env_steps: int | None = Field(None, ge=0)
    episodes: int | None = Field(None, ge=0)


class FinishIn(BaseModel):
    model_config = STRICT

    worker: WorkerName
    status: FinishStatus
    error: str | None = Field(None, max_length=20_000)
    traceback: str | None = Field(None, max_length=200_000)


# Records come from ``worker.reporting``; their known keys are typed so a bad
# value is a 422 naming it, further keys are kept as they are. Floats may be
# NaN/inf (a diverged loss is real data): they are stored as null because JSON
# cannot carry them.

OptFloat = float | None


class EpisodeRecord(BaseModel):
    model_config = ConfigDict(extra="allow", populate_by_name=True)

    episode: int = Field(ge=0)
    env_steps: int = Field(ge=0)
    success: OptFloat = None
    return_: OptFloat = Field(None, alias="return")
    critic_loss: OptFloat = None
    actor_loss: OptFloat = None
    q_mean: OptFloat = None
    sigma_mean: OptFloat = None
    collisions: int | None = Field(None, ge=0)


class EvaluationRecord(BaseModel):
    model_config = ConfigDict(extra="allow")

    epoch: int = Field(ge=0)
    episode: int = Field(ge=0)
    env_steps: int = Field(ge=0)
    test_success: OptFloat = None
    safe_success: OptFloat = None
    test_return: OptFloat = None


#: Grids up to this many cells per side are accepted (config allows MAX_GRID).
MAX_GRID_SIDE = max(MAX_GRID, 256)


class GridRecord(BaseModel):
    # NaN cells are allowed (a diverged critic); they come back as null.
    model_config = ConfigDict(extra="allow")

    episode: int = Field(ge=0)
    shape: tuple[
        Annotated[int, Field(ge=1, le=MAX_GRID_SIDE)], Annotated[int, Field(ge=1, le=MAX_GRID_SIDE)]
    ]
    extent: tuple[float, float, float, float]
    values: list[list[float | None]] | list[float | None] | None = Field(
        None, description="Row-major sigma, nested [rows][cols] or flat."
    )
    values_b64: str | None = Field(
        None, description="base64 little-endian float32 (worker.reporting.encode_grid_values)."
    )

    @field_validator("extent")
    @classmethod
    def _finite_extent(cls, v: tuple[float, ...]) -> tuple[float, ...]:
        if not all(math.isfinite(x) for x in v):
            raise ValueError("extent must be finite")
        return v


class ResultsIn(BaseModel):
    model_config = STRICT

    worker: WorkerName
    episodes: list[EpisodeRecord] = Field(default_factory=list)
    evaluations: list[EvaluationRecord] = Field(default_factory=list)
    grids: list[GridRecord] = Field(default_factory=list)


# --- serialisation ----------------------------------------------------------


def iso(value: datetime | None) -> str | None:
    return None if value is None else value.isoformat()


def run_out(run: Run) -> dict[str, Any]:
    """The run object of the API (``docs/api.md``)."""
    return {
        "id": run.id,
        "sweep_id": run.sweep_id,
        "status": run.status,
        "config": run.config,
        "tags": run.tags,
        "name": run.name,
        "attempts": run.attempts,
        "worker": run.worker,
        "lease_expires_at": iso(run.lease_expires_at),
        "env_steps": run.env_steps,
        "total_steps": run.total_steps,
        "episodes": run.episodes,
        "latest_test_success": run.latest_test_success,
        "error": run.error,
        "traceback": run.traceback,
        "created_at": iso(run.created_at),
        "started_at": iso(run.started_at),
        "finished_at": iso(run.finished_at),
        "updated_at": iso(run.updated_at),
        "code_version": run.code_version,
        "cancel_requested": run.cancel_requested,
        "checkpoint_episode": run.checkpoint_episode,
    }


def sweep_out(sweep: Sweep, counts: dict[str, int] | None = None) -> dict[str, Any]:
    """The sweep object; ``counts`` maps status -> runs (all statuses present)."""
    out: dict[str, Any] = {
        "id": sweep.id,
        "name": sweep.name,
        "tags": sweep.tags,
        "base": sweep.base,
        "grid": sweep.grid,
        "created_at": iso(sweep.created_at),
    }
    if counts is not None:
        out["counts"] = counts
        out["total"] = sum(counts.values())
    return out


def finite_or_none(value: Any) -> Any:
    """Replace NaN/inf (at any depth) by None so the value is valid JSON."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, list | tuple):
        return [finite_or_none(v) for v in value]
    if isinstance(value, dict):
        return {k: finite_or_none(v) for k, v in value.items()}
    return value
