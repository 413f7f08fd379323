"""The worker protocol as the contract writes it: the client's clipped texts fit the server's
limits, the paths name the run, and the record models keep what they do not know."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from worker.contract.protocol import (
    FINISH_PATH,
    MAX_ERROR_CHARS,
    MAX_TRACEBACK_CHARS,
    ClaimIn,
    FinishIn,
    ResultsIn,
    clip_error,
    clip_traceback,
    run_path,
)


def test_clipped_texts_are_accepted_at_the_limits() -> None:
    error, tb = "E" * (3 * MAX_ERROR_CHARS), "T" * (3 * MAX_TRACEBACK_CHARS) + "last frame"
    body = FinishIn(
        worker="h:1", status="failed", error=clip_error(error), traceback=clip_traceback(tb)
    )
    assert body.error is not None and len(body.error) <= MAX_ERROR_CHARS
    assert body.error.startswith("EEE") and body.error.endswith("[truncated]")
    assert body.traceback is not None and len(body.traceback) <= MAX_TRACEBACK_CHARS
    assert body.traceback.endswith("last frame")  # the failing frame is kept
    assert clip_error("short") == "short" and clip_traceback(None) is None
    with pytest.raises(ValidationError, match="error"):
        FinishIn(worker="h:1", status="failed", error=error)
    with pytest.raises(ValidationError, match="status"):
        FinishIn.model_validate({"worker": "h:1", "status": "exploded"})


def test_paths_and_bodies_on_the_wire() -> None:
    assert run_path(FINISH_PATH, 7) == "/worker/runs/7/finish"
    assert ClaimIn(worker="h:1", code_version="v").model_dump(exclude_none=True) == {
        "worker": "h:1",
        "code_version": "v",
    }
    with pytest.raises(ValidationError, match="extra"):
        ClaimIn.model_validate({"worker": "h:1", "colour": "red"})


def test_records_keep_unknown_keys_and_type_the_known_ones() -> None:
    body = ResultsIn.model_validate(
        {
            "worker": "h:1",
            "episodes": [{"episode": 0, "env_steps": 50, "return": -3.0, "goal": [1, 2, 3]}],
        }
    )
    (row,) = body.episodes
    assert row.return_ == -3.0 and row.model_dump(by_alias=True)["goal"] == [1, 2, 3]
    with pytest.raises(ValidationError, match="env_steps"):
        ResultsIn.model_validate({"worker": "h:1", "episodes": [{"episode": 0, "env_steps": -1}]})
