"""Run statuses and the sets the service, the clients and the UI group them by.

State machine (``backend`` enforces it)::

    queued --claim--> running --finish--> succeeded | failed | cancelled
       ^                 |  lease expired: attempts < max -> queued, else failed
       +--retry-- failed | cancelled
"""

from __future__ import annotations

from typing import Literal, get_args

RunStatus = Literal["queued", "running", "succeeded", "failed", "cancelled"]

QUEUED: RunStatus = "queued"
RUNNING: RunStatus = "running"
SUCCEEDED: RunStatus = "succeeded"
FAILED: RunStatus = "failed"
CANCELLED: RunStatus = "cancelled"

#: The statuses a worker finishes a run with (``POST /api/worker/runs/{id}/finish``).
FinishStatus = Literal["succeeded", "failed", "cancelled"]

#: Every status, in lifecycle order (the database's CHECK constraint lists the same).
RUN_STATUSES: tuple[RunStatus, ...] = get_args(RunStatus)
#: Statuses a run never leaves on its own (only ``retry`` or ``delete`` touch it).
FINISHED_STATUSES: frozenset[str] = frozenset(get_args(FinishStatus))
#: Statuses of a run that still needs or holds a worker.
ACTIVE_STATUSES: frozenset[str] = frozenset({QUEUED, RUNNING})
#: Finished statuses that ``retry`` may requeue.
RETRYABLE_STATUSES: frozenset[str] = frozenset({FAILED, CANCELLED})
