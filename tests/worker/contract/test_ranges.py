"""The one range parser: what a grid value given as text means."""

from __future__ import annotations

import pytest

from worker.contract.ranges import RangeError, parse_grid_item, parse_values


@pytest.mark.parametrize(
    ("field", "text", "expected"),
    [
        ("seed", "0:3", [0, 1, 2]),  # stop excluded, like Python's range
        ("seed", "0:10:2", [0, 2, 4, 6, 8]),
        ("seed", "5:2:-1", [5, 4, 3]),
        ("seed", "7", [7]),
        ("seed", "1, 4,9", [1, 4, 9]),
        ("dropout", "0.1,0.2", [0.1, 0.2]),
        ("critic", "nn,mc_dropout", ["nn", "mc_dropout"]),
        ("planar_height", "null,0.5", [None, 0.5]),
        ("input_dropout", "true,false", [True, False]),
        ("obstacle_pos", "[[1.3,0.9,0.5],[1.2,0.9,0.5]]", [[1.3, 0.9, 0.5], [1.2, 0.9, 0.5]]),
        ("dropout", "[0.1, 0.3]", [0.1, 0.3]),
    ],
)
def test_values(field: str, text: str, expected: list) -> None:
    assert parse_values(field, text) == expected


@pytest.mark.parametrize(
    ("field", "text", "message"),
    [
        ("seed", "3:3", "seed: range '3:3' is empty (stop is excluded)"),
        ("seed", "0:3:0", "seed: invalid range '0:3:0', expected start:stop[:step]"),
        ("seed", "0:x", "seed: invalid range '0:x', expected start:stop[:step]"),
        ("seed", "0:1:2:3", "seed: invalid range"),
        ("dropout", "0.1:0.5", "dropout: ranges start:stop[:step] are for integer fields only"),
        ("dropout", "0.1,1.5", "dropout: invalid value '1.5'"),
        ("seed", "0.5", "seed: invalid value '0.5'"),
        ("critic", "nn,bayes", "critic: invalid value 'bayes'"),
        ("seed", " ", "seed: no values given"),
        ("seed", ",", "seed: no values given"),
        ("dropuot", "0.1", "dropuot: not a TrainConfig field (did you mean 'dropout'?)"),
        ("obstacle_pos", "[1,2", "obstacle_pos: invalid JSON list"),
        ("obstacle_pos", "[]", "obstacle_pos: expected a non-empty JSON list"),
    ],
)
def test_errors_name_the_field(field: str, text: str, message: str) -> None:
    with pytest.raises(RangeError) as err:
        parse_values(field, text)
    assert str(err.value).startswith(message)
    assert err.value.field == field


def test_grid_item() -> None:
    assert parse_grid_item(" seed = 0:3 ") == ("seed", "0:3")
    with pytest.raises(RangeError, match="expected NAME=VALUES"):
        parse_grid_item("seed")
    with pytest.raises(RangeError, match="seed: no values given"):
        parse_grid_item("seed=")
    with pytest.raises(RangeError, match="not a TrainConfig field"):
        parse_grid_item("sed=1")
