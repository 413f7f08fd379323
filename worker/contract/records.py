"""The record schemas: the keys of every row the training loop reports.

The training loop (``worker.core.train``) emits plain JSON-able dicts; a run
folder, the HTTP reporter, the API and the UI read them by these keys.

- episode: ``episode`` (0-based index), ``env_steps`` (after the episode),
  ``success`` (0/1 at the last step), ``return``, ``collisions`` (steps in
  contact with the obstacle), ``initial_pos`` [x, y, z], ``goal`` [x, y, z],
  ``score_mean``, ``score_std``, ``score_min``, ``score_max``, ``score_chosen``
  (candidate scores = predictive std, ``None`` for the nn critic),
  ``critic_loss``, ``actor_loss``, ``q_mean``, ``sigma_mean`` (``None`` when no
  update ran yet), ``dropout_rates`` (list, concrete_dropout only, else
  ``None``), ``wall_time`` (seconds since the run started).
- evaluation: ``epoch`` (0-based), ``episode`` (training episodes so far),
  ``env_steps``, ``test_success``, ``safe_success`` (obstacle tasks, else
  ``None``), ``test_return``.
- grid: ``episode``, ``shape`` [rows, cols], ``extent`` [x0, x1, y0, y1],
  ``height`` (z of the plane), ``values_b64`` (row-major float32 sigma, rows
  along y, encoded by ``worker.contract.grids``), ``initial_pos`` [x, y],
  ``goal`` [x, y] or ``None``, ``obstacle`` [x0, x1, y0, y1] or ``None``.
- checkpoint upload: the file's bytes plus ``episode`` (the checkpoint covers
  episodes ``< episode``) and ``worker`` as query parameters.

:class:`EpisodeRecord`, :class:`EvaluationRecord` and :class:`GridRecord` are how the API
validates them (``POST /api/worker/runs/{id}/results``, ``worker.contract.protocol``): the
known keys typed so a bad value is a 422 naming it, further keys kept as they are. Floats
may be NaN/inf (a diverged loss is real data): they are stored as null because JSON cannot
carry them.
"""

from __future__ import annotations

import math
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Field, field_validator

from worker.contract.config import MAX_GRID
from worker.contract.fields import Count

Record = dict[str, Any]

EPISODE_KEYS: tuple[str, ...] = (
    "episode",
    "env_steps",
    "success",
    "return",
    "collisions",
    "initial_pos",
    "goal",
    "score_mean",
    "score_std",
    "score_min",
    "score_max",
    "score_chosen",
    "critic_loss",
    "actor_loss",
    "q_mean",
    "sigma_mean",
    "dropout_rates",
    "wall_time",
)
EVALUATION_KEYS: tuple[str, ...] = (
    "epoch",
    "episode",
    "env_steps",
    "test_success",
    "safe_success",
    "test_return",
)
GRID_KEYS: tuple[str, ...] = (
    "episode",
    "shape",
    "extent",
    "height",
    "values_b64",
    "initial_pos",
    "goal",
    "obstacle",
)
CHECKPOINT_PARAMS: tuple[str, ...] = ("episode", "worker")

#: Header of every worker call on a claimed run: the lease token its claim gave out.
LEASE_HEADER = "X-Ugarl-Lease"
#: Headers of a checkpoint download: the episode it covers (< E) and its SHA-256 (hex).
CHECKPOINT_EPISODE_HEADER = "X-Checkpoint-Episode"
CHECKPOINT_SHA256_HEADER = "X-Checkpoint-Sha256"
#: Environment variable through which ``ugarl serve`` names itself to its own local workers.
LOCAL_POOL_ENV = "UGARL_LOCAL_POOL"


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
