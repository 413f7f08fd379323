"""A worker's config vocabulary: what it reads, and which stored configs it can train."""

from __future__ import annotations

from typing import get_args

import pytest

from worker.client.claim import READS
from worker.contract.compat import (
    MAX_FIELD_VALUES,
    MAX_VOCABULARY_CHARS,
    parse_vocabulary,
    readable_config,
    unreadable,
    vocabulary,
)
from worker.contract.config import CRITICS, TASKS, LearnerMasks, TrainConfig
from worker.contract.protocol import CONFIG_VOCABULARY_HEADER


def test_the_vocabulary_is_every_field_with_each_literal_s_values() -> None:
    vocab = vocabulary()
    assert list(vocab) == list(TrainConfig.model_fields)
    assert vocab["task"] == list(TASKS) and vocab["critic"] == list(CRITICS)
    assert vocab["learner_masks"] == list(get_args(LearnerMasks))
    assert vocab["seed"] is None and vocab["obstacle_pos"] is None
    # What a worker sends with its claims, and the server reads back the same.
    assert parse_vocabulary(READS[CONFIG_VOCABULARY_HEADER]) == vocab


def test_an_older_worker_reads_what_is_at_its_default_and_nothing_else() -> None:
    older = vocabulary()
    del older["learner_masks"]
    older["critic"] = ["nn", "mc_dropout"]
    plain = TrainConfig(task="push", critic="mc_dropout").model_dump(mode="json")
    assert unreadable(plain, vocabulary()) == [] and unreadable(plain, older) == []
    mine = readable_config(plain, older)
    assert "learner_masks" not in mine and TrainConfig.model_validate(mine) == TrainConfig(
        task="push", critic="mc_dropout"
    )
    row = {**plain, "learner_masks": "row"}
    assert unreadable(row, older) == ["learner_masks='row'"]
    svi = {**plain, "critic": "svi", "future_field": 3}
    assert unreadable(svi, older) == ["critic='svi'", "future_field=3"]
    assert unreadable(svi, vocabulary()) == ["future_field=3"]  # not this code's either


@pytest.mark.parametrize(
    ("text", "says"),
    [
        ('{"Seed": null}', "Seed"),
        ('{"seed": 3}', "seed"),
        ('{"critic": ["x"' + ', "y"' * MAX_FIELD_VALUES + "]}", "critic"),
        ("[1, 2]", "an object"),
        ("{", "JSON"),
        ('{"a": null' + " " * MAX_VOCABULARY_CHARS + "}", "longer than"),
    ],
)
def test_a_bad_vocabulary_is_refused_with_what_is_wrong(text: str, says: str) -> None:
    with pytest.raises(ValueError, match=says):
        parse_vocabulary(text)
