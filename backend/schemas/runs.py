"""Runs: the create body, the run object and the read-side responses."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from backend.models import Run
from backend.schemas.common import STRICT, Name, Seed, Tag, Timestamp, iso
from worker.contract.config import TrainConfig
from worker.contract.statuses import RunStatus


class StrictTrainConfig(TrainConfig):
    """``TrainConfig`` that also rejects NaN and infinities anywhere (JSON allows them)."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True, allow_inf_nan=False)


class RunCreate(BaseModel):
    """``POST /api/runs``: one run per seed (``config.seed`` is overridden by each)."""

    model_config = STRICT

    config: StrictTrainConfig = Field(default_factory=StrictTrainConfig)
    seeds: list[Seed] | None = Field(None, min_length=1)
    tags: list[Tag] = Field(default_factory=list, max_length=32)
    name: Name | None = None


class RetryIn(BaseModel):
    """``POST /api/runs/{id}/retry``: resume from the stored checkpoint or start over."""

    model_config = ConfigDict(extra="forbid", populate_by_name=True)

    start: Literal["checkpoint", "scratch"] = Field(
        "checkpoint",
        alias="from",
        description="'checkpoint': keep the rows it covers and resume from it (409 if its "
        "file is missing or altered); 'scratch': delete the run's rows and checkpoint first.",
    )


class RunPatch(BaseModel):
    """``PATCH /api/runs/{id}``: rename or retag a run (its config and results never change)."""

    model_config = STRICT

    name: Name | None = None
    tags: list[Tag] | None = Field(None, max_length=32, description="Replaces the run's tags.")


class ContinueIn(BaseModel):
    """``POST /api/runs/{id}/continue``: a new run trained on from a succeeded run's end."""

    model_config = STRICT

    steps: int = Field(description="The new budget in env steps; more than the source's.")
    name: Name | None = Field(None, description="Default: the source's name and the budget.")
    tags: list[Tag] = Field(
        default_factory=list,
        max_length=32,
        description="The new run's tags (none are copied: the source keeps its study tags).",
    )


class RunOut(BaseModel):
    """The run object of the API."""

    id: int
    sweep_id: int | None
    status: RunStatus
    config: dict[str, Any] = Field(description="The full validated TrainConfig (every field).")
    tags: list[str]
    name: str
    attempts: int
    worker: str | None
    node_id: str | None = Field(None, description="Cluster node of the last claim (Ray executor).")
    node_ip: str | None = Field(None, description="That node's IP address.")
    task_id: str | None = Field(None, description="Cluster task of the last claim (Ray task id).")
    lease_expires_at: Timestamp | None
    env_steps: int
    total_steps: int
    episodes: int
    latest_test_success: float | None
    error: str | None
    traceback: str | None
    created_at: Timestamp
    started_at: Timestamp | None
    finished_at: Timestamp | None
    updated_at: Timestamp
    code_version: str | None = Field(description="The server's at creation, the worker's at claim.")
    continued_from: int | None = Field(
        None, description="The run whose final checkpoint this one continued."
    )
    cancel_requested: bool
    checkpoint_episode: int | None = Field(
        description="The stored checkpoint covers episodes < this (null: none)."
    )
    can_continue: bool = Field(
        description="POST /runs/{id}/continue accepts it: succeeded, with its final checkpoint."
    )


class RunsOut(BaseModel):
    runs: list[RunOut]


class RunPage(BaseModel):
    runs: list[RunOut]
    total: int = Field(description="Runs matching the filters (for paging).")


class MetricsOut(BaseModel):
    """Stored rows exactly as uploaded (keys in ``worker.contract.records``; NaN as null)."""

    episodes: list[dict[str, Any]]
    evaluations: list[dict[str, Any]]


class GridIndexItem(BaseModel):
    episode: int
    shape: tuple[int, int]


class GridOut(BaseModel):
    """A grid record: ``values`` [rows][cols] (rows along y, null for NaN) or ``values_b64``."""

    model_config = ConfigDict(extra="allow")

    episode: int
    shape: tuple[int, int]
    extent: tuple[float, float, float, float]
    values: list[list[float | None]] | None = None
    values_b64: str | None = Field(None, description="Only with encoding=b64.")


class GridsOut(BaseModel):
    """The grid index, or with ``full=1`` every grid record."""

    grids: list[GridOut] | list[GridIndexItem]


def run_out(run: Run) -> dict[str, Any]:
    """The run object of the API as a dict (also sent by the event stream)."""
    return {
        "id": run.id,
        "sweep_id": run.sweep_id,
        "status": run.status,
        "config": run.config,
        "tags": run.tags,
        "name": run.name,
        "attempts": run.attempts,
        "worker": run.worker,
        "node_id": run.node_id,
        "node_ip": run.node_ip,
        "task_id": run.task_id,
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
        "continued_from": run.continued_from,
        "cancel_requested": run.cancel_requested,
        "checkpoint_episode": run.checkpoint_episode,
        "can_continue": run.continuable,
    }
