"""The worker protocol (``/api/worker``): its bodies are the contract's
(``worker.contract.protocol``), which the worker client builds and reads too; the claim's
answer declares its ``run`` as the API's run object."""

from __future__ import annotations

from backend.schemas.runs import RunOut
from worker.contract import protocol
from worker.contract.protocol import (
    CheckpointOut,
    ClaimIn,
    FinishIn,
    HeartbeatIn,
    HeartbeatOut,
    ReleaseIn,
    ResultsIn,
    ResultsOut,
)

__all__ = [
    "CheckpointOut",
    "ClaimIn",
    "ClaimOut",
    "FinishIn",
    "HeartbeatIn",
    "HeartbeatOut",
    "ReleaseIn",
    "ResultsIn",
    "ResultsOut",
]


# The claim's answer, run as the API's run object (no docstring: the schema stays as it was).
class ClaimOut(protocol.ClaimOut[RunOut]):
    pass
