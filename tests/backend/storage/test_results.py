"""Result uploads: idempotent upserts, NaN as null, grids in both encodings, reads in order."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from backend.db import Database
from backend.errors import Conflict, Invalid
from backend.models import Grid
from backend.settings import Settings
from backend.storage import leases, results
from backend.storage.common import LeaseHolder
from tests.support.records import episode_row, eval_row, grid_row
from worker.contract.grids import encode_grid_values
from worker.contract.records import EpisodeRecord, EvaluationRecord, GridRecord

from .conftest import load, queue

#: run id -> the lease token its claim gave out
LEASES: dict[int, str] = {}


@pytest.fixture
def held(db: Database, settings: Settings) -> int:
    (rid,) = queue(db)
    with db.write() as s:
        _, LEASES[rid] = leases.claim(s, "w:1", settings)  # type: ignore[misc]
    return rid


def _upload(db: Database, settings: Settings, rid: int, episodes=(), evaluations=(), grids=()):
    with db.write() as s:
        return results.upload_results(
            s,
            LeaseHolder(rid, LEASES[rid], "w:1"),
            settings=settings,
            episodes=[EpisodeRecord.model_validate(r) for r in episodes],
            evaluations=[EvaluationRecord.model_validate(r) for r in evaluations],
            grids=[GridRecord.model_validate(r) for r in grids],
        )


def _metrics(db: Database, rid: int, since: int = 0) -> dict:
    with db.read() as s:
        return json.loads(results.metrics_json(s, rid, since))


def test_repeated_and_overlapping_batches_leave_one_row_per_key(
    db: Database, settings: Settings, held: int
) -> None:
    batch = [episode_row(e) for e in range(4)]
    assert _upload(db, settings, held, batch, [eval_row(0, 2, 100, 0.5)]) == {
        "episodes": 4,
        "evaluations": 1,
        "grids": 0,
    }
    _upload(db, settings, held, batch)  # a retried request
    _upload(db, settings, held, [episode_row(3, success=1.0), episode_row(4)])  # overlap
    _upload(db, settings, held, [], [eval_row(0, 2, 100, 0.75)])  # the same epoch again
    m = _metrics(db, held)
    assert [r["episode"] for r in m["episodes"]] == [0, 1, 2, 3, 4]
    assert m["episodes"][3]["success"] == 1.0  # the later row won
    assert [(r["epoch"], r["test_success"]) for r in m["evaluations"]] == [(0, 0.75)]
    run = load(db, held)
    assert (run.episodes, run.env_steps, run.latest_test_success) == (5, 250, 0.75)
    assert m["episodes"][0] == json.loads(json.dumps(episode_row(0)))  # stored as sent


def test_last_row_wins_inside_one_batch(db: Database, settings: Settings, held: int) -> None:
    _upload(db, settings, held, [episode_row(0, success=0.0), episode_row(0, success=1.0)])
    assert [r["success"] for r in _metrics(db, held)["episodes"]] == [1.0]


def test_non_finite_floats_are_stored_as_null(db: Database, settings: Settings, held: int) -> None:
    row = episode_row(0, critic_loss=math.nan, q_mean=-math.inf, extra=[1.0, math.nan])
    _upload(db, settings, held, [row])
    (stored,) = _metrics(db, held)["episodes"]
    assert stored["critic_loss"] is None and stored["q_mean"] is None
    assert stored["extra"] == [1.0, None]


def test_metrics_since_filters_by_episode(db: Database, settings: Settings, held: int) -> None:
    evals = [eval_row(k, 2 * (k + 1), 100 * (k + 1), 0.1) for k in range(3)]
    _upload(db, settings, held, [episode_row(e) for e in range(6)], evals)
    m = _metrics(db, held, since=4)
    assert [r["episode"] for r in m["episodes"]] == [4, 5]
    assert [r["epoch"] for r in m["evaluations"]] == [1, 2]  # evaluations at episodes 4 and 6


def test_grids_round_trip_in_both_encodings(db: Database, settings: Settings, held: int) -> None:
    values = np.array([[0.1, 0.2, np.nan], [1.5, 2.0, 3.25]], dtype=np.float32)
    b64 = {**grid_row(1, [[0.0]]), "shape": [2, 3], "values": None}
    b64["values_b64"] = encode_grid_values(values)
    nested = grid_row(0, [[0.1, 0.2, None], [1.5, 2.0, 3.25]], goal=[0.5, 0.5])
    assert _upload(db, settings, held, grids=[nested, b64])["grids"] == 2
    with db.read() as s:
        as_lists = json.loads(results.grids_json(s, held, 0, "list"))["grids"]
        as_b64 = json.loads(results.grids_json(s, held, 0, "b64"))["grids"]
        assert results.grid_index(s, held, 1) == [{"episode": 1, "shape": [2, 3]}]
        stored = [s.get(Grid, (held, e)).values for e in (0, 1)]  # type: ignore[union-attr]
    assert stored[0] == stored[1] == values.tobytes()
    for g in as_lists:
        assert g["values"] == [[0.1, 0.2, None], [1.5, 2.0, 3.25]]  # shortest float32 text
        assert g["extent"] == [0.0, 1.0, 0.0, 1.0] and g["height"] == 0.42
    assert as_lists[0]["goal"] == [0.5, 0.5]
    assert [g["values_b64"] for g in as_b64] == [encode_grid_values(values)] * 2


@pytest.mark.parametrize(
    ("grid", "where", "message"),
    [
        ({"shape": [2, 2], "values": [[1.0, 2.0]]}, "values", "2 values, expected 2x2"),
        ({"shape": [1, 1], "values": None, "values_b64": "!!"}, "values_b64", "not valid base64"),
        (
            {"shape": [2, 2], "values": None, "values_b64": encode_grid_values([1.0])},
            "values_b64",
            "4 bytes, expected 2x2 float32 = 16",
        ),
        ({"shape": [1, 1], "values": None}, "values", "give values"),
    ],
)
def test_bad_grid_is_422_at_the_field_and_stores_nothing(
    db: Database, settings: Settings, held: int, grid: dict, where: str, message: str
) -> None:
    with pytest.raises(Invalid) as err:
        _upload(db, settings, held, [episode_row(0)], grids=[{**grid_row(0, [[0.0]]), **grid}])
    (detail,) = err.value.detail
    assert detail["loc"] == ["body", "grids", 0, where] and message in detail["msg"]
    assert _metrics(db, held)["episodes"] == []


def test_only_the_lease_holder_uploads(db: Database, settings: Settings, held: int) -> None:
    with db.write() as s, pytest.raises(Conflict, match="not held by worker 'w:2'"):
        results.upload_results(s, LeaseHolder(held, LEASES[held], "w:2"), settings=settings)
