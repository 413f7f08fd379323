"""The worker protocol (``/api/worker``, docs/api.md): paths, request and response bodies, limits.

The server validates with these models (``backend/api/routes/worker.py``) and the worker
client builds its requests and reads the answers with them (``worker/client/``), so a field,
a path or a limit is written here once. A claimed run's calls carry its lease in
``records.LEASE_HEADER``; a checkpoint upload is raw bytes with ``records.CHECKPOINT_PARAMS``
as query parameters.
"""

from __future__ import annotations

from typing import Generic, TypeVar

from pydantic import BaseModel, Field

from worker.contract.fields import STRICT, Count, Int64, Text, Timestamp, WorkerName
from worker.contract.records import EpisodeRecord, EvaluationRecord, GridRecord
from worker.contract.statuses import FinishStatus

# --------------------------------------------------------------------------- paths

#: Paths under the API root (``.../api``); ``{run_id}`` is the claimed run's id.
CLAIM_PATH = "/worker/claim"
HEARTBEAT_PATH = "/worker/runs/{run_id}/heartbeat"
RESULTS_PATH = "/worker/runs/{run_id}/results"
CHECKPOINT_PATH = "/worker/runs/{run_id}/checkpoint"
RECORDING_PATH = "/worker/runs/{run_id}/recording"
FINISH_PATH = "/worker/runs/{run_id}/finish"
RELEASE_PATH = "/worker/runs/{run_id}/release"


#: Header of a claim: the worker's config vocabulary (JSON, ``worker.contract.compat``), so the
#: server hands it only runs it can read. A server that predates it ignores it.
CONFIG_VOCABULARY_HEADER = "X-Ugarl-Config-Vocabulary"


def run_path(template: str, run_id: int) -> str:
    """``template`` (one of the ``*_PATH`` with ``{run_id}``) for run ``run_id``."""
    return template.format(run_id=int(run_id))


# --------------------------------------------------------------------------- limits

#: The longest ``error`` and ``traceback`` a finish may carry (characters).
MAX_ERROR_CHARS = 20_000
MAX_TRACEBACK_CHARS = 200_000
#: The longest ``code_version``, ``pool`` and placement texts of a claim.
MAX_CODE_VERSION_CHARS = 100
MAX_POOL_CHARS = 64
MAX_PLACEMENT_CHARS = 100


# --------------------------------------------------------------------------- bodies


class ClaimIn(BaseModel):
    model_config = STRICT

    worker: WorkerName
    code_version: Text | None = Field(
        None,
        max_length=MAX_CODE_VERSION_CHARS,
        description="The worker's git sha or package version.",
    )
    pool: str | None = Field(
        None,
        max_length=MAX_POOL_CHARS,
        description="Set by the server's own local workers (UGARL_LOCAL_POOL): its instance id.",
    )
    run_id: Int64 | None = Field(
        None, ge=1, description="Claim this queued run only (an executor's task); None = oldest."
    )
    node_id: str | None = Field(
        None, max_length=MAX_PLACEMENT_CHARS, description="Cluster node of the claimer."
    )
    node_ip: str | None = Field(
        None, max_length=MAX_PLACEMENT_CHARS, description="IP address of that node."
    )
    task_id: str | None = Field(
        None, max_length=MAX_PLACEMENT_CHARS, description="Cluster task of the claimer."
    )


class ClaimedCheckpoint(BaseModel):
    episode: int = Field(description="The checkpoint covers episodes < episode.")


#: How a claim's answer holds the run: a plain dict for the client, the API's RunOut for the server.
RunT = TypeVar("RunT")


class ClaimOut(BaseModel, Generic[RunT]):
    """A claim's answer (200; 204 when nothing is queued). ``run`` is the run object of
    ``GET /api/runs/{id}`` (the server declares its schema)."""

    run: RunT
    checkpoint: ClaimedCheckpoint | None = Field(description="Resume from it (null: start fresh).")
    lease: str = Field(
        description="The lease token: every later call on this run sends it as X-Ugarl-Lease."
    )


class HeartbeatIn(BaseModel):
    model_config = STRICT

    worker: WorkerName
    env_steps: Count | None = None
    episodes: Count | None = None


class HeartbeatOut(BaseModel):
    cancelled: bool = Field(description="Stop and finish as cancelled.")
    lost: bool = Field(description="The lease went elsewhere: stop, do not finish.")
    lease_expires_at: Timestamp | None


class ReleaseIn(BaseModel):
    model_config = STRICT

    worker: WorkerName


class ResultsIn(BaseModel):
    model_config = STRICT

    worker: WorkerName
    episodes: list[EpisodeRecord] = Field(default_factory=list)
    evaluations: list[EvaluationRecord] = Field(default_factory=list)
    grids: list[GridRecord] = Field(default_factory=list)


#: The record lists of a results body, in the order the client sends them.
RESULT_KINDS: tuple[str, ...] = ("episodes", "evaluations", "grids")


class ResultsOut(BaseModel):
    """How many records of each kind were upserted."""

    episodes: int
    evaluations: int
    grids: int


class CheckpointOut(BaseModel):
    episode: int
    bytes: int
    sha256: str = Field(description="SHA-256 (hex) of the stored bytes, checked at download.")


class FinishIn(BaseModel):
    model_config = STRICT

    worker: WorkerName
    status: FinishStatus
    error: Text | None = Field(None, max_length=MAX_ERROR_CHARS)
    traceback: Text | None = Field(None, max_length=MAX_TRACEBACK_CHARS)


def clip_error(error: str | None) -> str | None:
    """``error`` within :data:`MAX_ERROR_CHARS`, keeping its head (where the message is)."""
    if error is None or len(error) <= MAX_ERROR_CHARS:
        return error
    return error[: MAX_ERROR_CHARS - 20] + " ... [truncated]"


def clip_traceback(text: str | None) -> str | None:
    """``text`` within :data:`MAX_TRACEBACK_CHARS`, keeping its tail (the failing frame)."""
    if text is None or len(text) <= MAX_TRACEBACK_CHARS:
        return text
    return "[truncated] ...\n" + text[-(MAX_TRACEBACK_CHARS - 20) :]
