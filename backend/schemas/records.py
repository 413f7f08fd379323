"""The records a worker uploads (keys in ``worker.contract.records``).

Known keys are typed so a bad value is a 422 naming it; further keys are kept
as they are. Floats may be NaN/inf (a diverged loss is real data): they are
stored as null because JSON cannot carry them.
"""

from __future__ import annotations

import math
from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field, field_validator

from backend.schemas.common import Count
from worker.contract.config import MAX_GRID

OptFloat = float | None


class EpisodeRecord(BaseModel):
    model_config = ConfigDict(extra="allow", populate_by_name=True)

    episode: Count
    env_steps: Count
    success: OptFloat = None
    return_: OptFloat = Field(None, alias="return")
    critic_loss: OptFloat = None
    actor_loss: OptFloat = None
    q_mean: OptFloat = None
    sigma_mean: OptFloat = None
    collisions: Count | None = None


class EvaluationRecord(BaseModel):
    model_config = ConfigDict(extra="allow")

    epoch: Count
    episode: Count
    env_steps: Count
    test_success: OptFloat = None
    safe_success: OptFloat = None
    test_return: OptFloat = None


#: Grids up to this many cells per side are accepted (config allows MAX_GRID).
MAX_GRID_SIDE = max(MAX_GRID, 256)
GridSide = Annotated[int, Field(ge=1, le=MAX_GRID_SIDE)]


class GridRecord(BaseModel):
    # NaN cells are allowed (a diverged critic); they come back as null.
    model_config = ConfigDict(extra="allow")

    episode: Count
    shape: tuple[GridSide, GridSide]
    extent: tuple[float, float, float, float]
    values: list[list[float | None]] | list[float | None] | None = Field(
        None, description="Row-major sigma, nested [rows][cols] or flat."
    )
    values_b64: str | None = Field(
        None, description="base64 little-endian float32 (worker.contract.grids)."
    )

    @field_validator("extent")
    @classmethod
    def _finite_extent(cls, v: tuple[float, ...]) -> tuple[float, ...]:
        if not all(math.isfinite(x) for x in v):
            raise ValueError("extent must be finite")
        return v
