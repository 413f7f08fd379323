"""``GET /api/compare``: curves aggregated across seeds (maths in ``backend.storage.compare``)."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, Field

Curve = list[float | None]


class SeedCurve(BaseModel):
    run: int
    seed: int
    name: str
    env_steps: list[int]
    values: Curve = Field(description="The run's (smoothed) values at its own env steps.")


class CompareGroup(BaseModel):
    key: dict[str, Any] = Field(description="The group's config values.")
    label: str
    task: str | None = Field(description="null when the group mixes tasks.")
    runs: list[int]
    env_steps: list[int]
    mean: Curve
    std: Curve
    ci_low: Curve
    ci_high: Curve
    n: list[int] = Field(description="Runs defined at each env step.")
    seeds: list[SeedCurve]


class CompareOut(BaseModel):
    metric: str
    group_by: list[str]
    smooth: int
    band: str
    groups: list[CompareGroup]
