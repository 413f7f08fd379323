"""Sweeps: the create body and the sweep objects."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, Field

from backend.models import Sweep
from backend.schemas.common import STRICT, Name, Tag, Timestamp, iso
from backend.schemas.runs import RunOut


class SweepCreate(BaseModel):
    """``POST /api/sweeps`` and ``/api/sweeps/preview``: the base config times the grid.

    ``base`` and ``grid`` stay raw here: each combination is validated as a whole
    by ``TrainConfig`` (a base value may only be valid together with a grid value).
    """

    model_config = STRICT

    base: dict[str, Any] = Field(default_factory=dict)
    grid: dict[str, list[Any] | str] = Field(
        default_factory=dict,
        description=(
            "Per config field, a list of values or text in the range syntax of "
            "worker.contract.ranges: '0:3' (0, 1, 2; stop excluded), '0:10:2', '0.1,0.2'."
        ),
    )
    name: Name | None = None
    tags: list[Tag] = Field(default_factory=list, max_length=32)


class SweepOut(BaseModel):
    """The sweep object: ``grid`` maps each field to its (parsed) value list."""

    id: int
    name: str | None
    tags: list[str]
    base: dict[str, Any]
    grid: dict[str, list[Any]]
    created_at: Timestamp
    counts: dict[str, int] = Field(description="status -> runs, every status present.")
    total: int


class SweepDetail(SweepOut):
    runs: list[RunOut] = Field(description="Oldest first.")


class SweepCreated(BaseModel):
    sweep: SweepOut
    runs: list[RunOut]


class SweepList(BaseModel):
    sweeps: list[SweepOut]


class SweepPreview(BaseModel):
    """What ``POST /api/sweeps`` would queue, with nothing stored."""

    count: int
    grid: dict[str, list[Any]] = Field(description="Each grid field's parsed value list.")
    names: list[str] = Field(description="The run names, in creation order.")


def sweep_out(sweep: Sweep, counts: dict[str, int]) -> dict[str, Any]:
    """The sweep object; ``counts`` maps status -> runs (all statuses present)."""
    return {
        "id": sweep.id,
        "name": sweep.name,
        "tags": sweep.tags,
        "base": sweep.base,
        "grid": sweep.grid,
        "created_at": iso(sweep.created_at),
        "counts": counts,
        "total": sum(counts.values()),
    }
