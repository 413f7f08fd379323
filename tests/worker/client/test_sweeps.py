"""The sweep client's offline checks: the text goes to the server, the values are checked here."""

from __future__ import annotations

import json
import re

import pytest

from worker.client.sweeps import SweepError, id_ranges, load_base, parse_grid


def test_parse_grid_keeps_the_text_and_checks_the_values() -> None:
    texts, values = parse_grid(["seed=0:3", "dropout = 0.1,0.2", "critic=nn,mc_dropout"])
    assert texts == {"seed": "0:3", "dropout": "0.1,0.2", "critic": "nn,mc_dropout"}
    assert values == {"seed": [0, 1, 2], "dropout": [0.1, 0.2], "critic": ["nn", "mc_dropout"]}


@pytest.mark.parametrize(
    ("items", "message"),
    [
        (["seed=0:3", "seed=1"], "seed: given twice in --grid"),
        (["dropuot=0.1"], "dropuot: not a TrainConfig field (did you mean 'dropout'?)"),
        (["seed=3:3"], "seed: range '3:3' is empty (stop is excluded)"),
        (["seed"], "expected NAME=VALUES"),
    ],
)
def test_parse_grid_errors_name_the_field(items: list[str], message: str) -> None:
    with pytest.raises(SweepError, match=re.escape(message)):
        parse_grid(items)


def test_load_base(tmp_path) -> None:
    assert load_base(None) == {}
    assert load_base('{"task": "reach_2d"}') == {"task": "reach_2d"}
    f = tmp_path / "base.json"
    f.write_text(json.dumps({"steps": 100}))
    assert load_base(str(f)) == {"steps": 100}
    with pytest.raises(SweepError, match="stepz: not a TrainConfig field"):
        load_base('{"stepz": 1}')
    with pytest.raises(SweepError, match="not valid JSON"):
        load_base("{oops")


def test_id_ranges() -> None:
    assert id_ranges([]) == "none"
    assert id_ranges([7, 1, 2, 3, 9, 10]) == "1-3, 7, 9-10"
