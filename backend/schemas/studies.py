"""Studies: the list of study files and one study's computed results.

The result's inner objects (figure series, heatmap cells, claim pairs) are produced by
``worker.study.results.compute`` and documented there; they are passed through as objects.
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, Field


class StudySummary(BaseModel):
    name: str
    title: str | None = None
    figures: list[str] = Field(default_factory=list)
    claims: int = 0
    done: int = 0
    total: int = 0
    eta_seconds: float | None = None
    error: str | None = Field(None, description="Why the study file does not validate.")


class StudyList(BaseModel):
    studies: list[StudySummary]


class StudyDetail(BaseModel):
    """Everything the Studies page draws and ``ugarl study report`` writes."""

    name: str
    title: str
    seeds: list[int]
    progress: dict[str, Any] = Field(
        description="done/total, counts per status, missing runs with CPU-hours, ETA, per figure."
    )
    figures: list[dict[str, Any]] = Field(
        description="Per figure: budgets, runs used, panels of lines (mean and 95% CI band per "
        "point), heatmap rows, or the table."
    )
    claims: list[dict[str, Any]] = Field(
        description="Per claim: statistic, rule, per pair the estimate, 95% CI and verdict."
    )
