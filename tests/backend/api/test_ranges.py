"""One range syntax, parsed by the server: the CLI, the API and the form's body agree.

``seed=0:3`` means seeds 0, 1, 2 (stop excluded) whoever sends it. The browser
side (the form's request) is checked in the frontend tests; here the form's
body shape is posted directly.
"""

from __future__ import annotations

import json
import re
from typing import Any

import httpx
import pytest

from tests.support.records import TINY
from tests.support.server import LiveServer
from worker.cli import sweep as sweep_cli


def _runs(api: httpx.Client, sweep_id: int) -> list[dict[str, Any]]:
    return api.get(f"/sweeps/{sweep_id}").json()["runs"]


def _shape(runs: list[dict[str, Any]]) -> list[tuple[int, str]]:
    """What makes two sweeps the same: each run's seed and name, in creation order."""
    return [(r["config"]["seed"], r["name"].split("/", 1)[1]) for r in runs]


def test_cli_api_and_form_make_the_same_runs(
    shared_server: LiveServer, api: httpx.Client, capsys: pytest.CaptureFixture[str]
) -> None:
    grid = {"seed": "0:3", "dropout": "0.1,0.2"}
    code = sweep_cli.main(
        ["--api", shared_server.url, "--base", json.dumps(TINY), "--name", "cli"]
        + [arg for key, text in grid.items() for arg in ("--grid", f"{key}={text}")]
    )
    assert code == 0
    cli_id = int(re.search(r"sweep (\d+):", capsys.readouterr().out).group(1))

    form = api.post("/sweeps", json={"base": TINY, "grid": grid, "name": "form", "tags": []})
    assert form.status_code == 201, form.text
    lists = api.post(
        "/sweeps",
        json={"base": TINY, "grid": {"seed": [0, 1, 2], "dropout": [0.1, 0.2]}, "name": "lists"},
    )
    assert lists.status_code == 201, lists.text

    cli, by_form = _runs(api, cli_id), form.json()["runs"]
    assert sorted({r["config"]["seed"] for r in cli}) == [0, 1, 2]  # stop excluded
    assert _shape(cli) == _shape(by_form) == _shape(lists.json()["runs"])
    assert [r["config"] for r in cli] == [r["config"] for r in by_form]
    assert form.json()["sweep"]["grid"] == {"seed": [0, 1, 2], "dropout": [0.1, 0.2]}


def test_preview_parses_like_create(api: httpx.Client) -> None:
    body = api.post("/sweeps/preview", json={"base": TINY, "grid": {"seed": "0:10:4"}}).json()
    assert body == {
        "count": 3,
        "grid": {"seed": [0, 4, 8]},
        "names": ["reach_2d/mc_dropout/s0", "reach_2d/mc_dropout/s4", "reach_2d/mc_dropout/s8"],
    }


@pytest.mark.parametrize(
    ("grid", "field"),
    [
        ({"seed": "0:x"}, "seed"),
        ({"seed": "3:0"}, "seed"),  # empty: stop is excluded
        ({"dropout": "0:3"}, "dropout"),  # ranges are for integer fields
        ({"dropout": "0.1,high"}, "dropout"),
        ({"hidden": "64,0"}, "hidden"),  # outside the field's range
        ({"seed": ""}, "seed"),
    ],
)
def test_bad_range_is_422_naming_the_grid_key(
    api: httpx.Client, grid: dict[str, str], field: str
) -> None:
    before = api.get("/runs", params={"limit": 1}).json()["total"]
    for path in ("/sweeps", "/sweeps/preview"):
        resp = api.post(path, json={"base": TINY, "grid": grid})
        assert resp.status_code == 422, resp.text
        (err,) = resp.json()["detail"]
        assert err["loc"] == ["body", "grid", field], err
    assert api.get("/runs", params={"limit": 1}).json()["total"] == before
