"""Bad inputs get a 4xx that names the field, never a 5xx, and change nothing."""

from __future__ import annotations

import json
from typing import Any

import httpx
import pytest

from tests.support.records import TINY

JSON = {"content-type": "application/json"}


def _count(api: httpx.Client) -> int:
    return api.get("/runs", params={"limit": 1}).json()["total"]


def _post_raw(api: httpx.Client, path: str, body: bytes | str) -> httpx.Response:
    return api.post(path, content=body, headers=JSON)


@pytest.mark.parametrize(
    ("config", "field"),
    [
        ({"bogus": 1}, "bogus"),  # unknown field
        ({"dropout": 1.5}, "dropout"),  # out of range
        ({"dropout": 0}, "dropout"),
        ({"grid_size": 100_000}, "grid_size"),  # oversized grid
        ({"hidden": "wide"}, "hidden"),  # wrong type
        ({"steps": -5}, "steps"),
        ({"seed": 2**40}, "seed"),
        ({"task": "walk"}, "task"),
        ({"critic": 3}, "critic"),
        ({"obstacle_pos": [1, 2]}, "obstacle_pos"),
        ({"ucb_rho": 1.0, "critic": "nn"}, "ucb_rho"),  # cross-field rule
        ({"critic": "nn", "goal_selection": "argmax"}, "goal_selection"),
    ],
)
def test_bad_config_is_422_naming_the_field(
    api: httpx.Client, config: dict[str, Any], field: str
) -> None:
    before = _count(api)
    resp = api.post("/runs", json={"config": {**TINY, **config}})
    assert resp.status_code == 422, resp.text
    locs = [e["loc"] for e in resp.json()["detail"]]
    assert any(loc[:3] == ["body", "config", field] for loc in locs), locs
    assert _count(api) == before


@pytest.mark.parametrize("literal", ["NaN", "Infinity", "-Infinity"])
@pytest.mark.parametrize("field", ["dropout", "clip_obs", "lr_actor"])
def test_non_finite_numbers_rejected(api: httpx.Client, literal: str, field: str) -> None:
    body = '{"config": {"%s": %s}}' % (field, literal)  # noqa: UP031 - raw JSON on purpose
    resp = _post_raw(api, "/runs", body)
    assert resp.status_code == 422, resp.text
    assert resp.json()["detail"][0]["loc"] == ["body", "config", field]


def test_nan_inside_a_tuple_field_rejected(api: httpx.Client) -> None:
    resp = _post_raw(api, "/runs", '{"config": {"obstacle_pos": [NaN, 0.9, 0.5]}}')
    assert resp.status_code == 422
    assert resp.json()["detail"][0]["loc"] == ["body", "config", "obstacle_pos", 0]


@pytest.mark.parametrize(
    "body",
    [
        b"{not json",
        b'{"config": ',
        b"",
        b"[1, 2, 3]",
        b'"config"',
        b"null",
        b"\xff\xfe\x00garbage",
        b"[" * 100_000 + b"]" * 100_000,  # deeper than the JSON parser recurses
    ],
)
def test_malformed_bodies_are_4xx(api: httpx.Client, body: bytes) -> None:
    before = _count(api)
    for path in ("/runs", "/sweeps", "/sweeps/preview", "/worker/claim"):
        resp = _post_raw(api, path, body)
        assert 400 <= resp.status_code < 500, (path, body[:20], resp.status_code, resp.text[:200])
    assert _count(api) == before


def test_wrong_content_type_is_415(api: httpx.Client) -> None:
    resp = api.post(
        "/runs", content=json.dumps({"config": TINY}), headers={"content-type": "text/plain"}
    )
    assert resp.status_code == 415  # more cases in test_origins.py


def test_unknown_top_level_field(api: httpx.Client) -> None:
    resp = api.post("/runs", json={"config": TINY, "seedz": [1]})
    assert resp.status_code == 422
    assert resp.json()["detail"][0]["loc"] == ["body", "seedz"]


@pytest.mark.parametrize(
    ("body", "loc"),
    [
        ({"config": TINY, "seeds": [-1]}, ["body", "seeds", 0]),
        ({"config": TINY, "seeds": []}, ["body", "seeds"]),
        ({"config": TINY, "seeds": "0,1"}, ["body", "seeds"]),
        ({"config": TINY, "tags": ["x" * 65]}, ["body", "tags", 0]),
        ({"config": TINY, "tags": "x"}, ["body", "tags"]),
        ({"config": TINY, "name": ""}, ["body", "name"]),
        ({"config": "reach"}, ["body", "config"]),
    ],
)
def test_bad_run_fields(api: httpx.Client, body: dict[str, Any], loc: list[Any]) -> None:
    resp = api.post("/runs", json=body)
    assert resp.status_code == 422, resp.text
    assert resp.json()["detail"][0]["loc"] == loc


def test_too_many_seeds(api: httpx.Client) -> None:
    resp = api.post("/runs", json={"config": TINY, "seeds": list(range(1001))})
    assert resp.status_code == 422
    assert "max_sweep_runs=1000" in resp.json()["detail"][0]["msg"]


def test_oversized_json_body_is_413(api: httpx.Client) -> None:
    before = _count(api)
    big = b'{"config": {}, "name": "' + b"x" * (9 * 1024 * 1024) + b'"}'
    resp = _post_raw(api, "/runs", big)
    assert resp.status_code == 413
    assert _count(api) == before


def test_bad_worker_bodies(api: httpx.Client) -> None:
    assert api.post("/worker/claim", json={}).status_code == 422
    assert api.post("/worker/claim", json={"worker": ""}).status_code == 422
    assert api.post("/worker/claim", json={"worker": "w", "extra": 1}).status_code == 422
    resp = api.post("/worker/runs/1/results", json={"worker": "w", "episodes": [{"episode": -1}]})
    assert resp.status_code == 422
    locs = [e["loc"] for e in resp.json()["detail"]]
    assert ["body", "episodes", 0, "episode"] in locs
    resp = api.post("/worker/runs/1/finish", json={"worker": "w", "status": "exploded"})
    assert resp.status_code == 422
    assert resp.json()["detail"][0]["loc"] == ["body", "status"]
    assert api.post("/worker/runs/abc/heartbeat", json={"worker": "w"}).status_code == 422
    assert api.put("/worker/runs/1/checkpoint", content=b"x").status_code == 422  # no episode


def test_bad_compare_queries(api: httpx.Client) -> None:
    (run,) = api.post("/runs", json={"config": TINY}).json()["runs"]
    rid = run["id"]
    for params, field in (
        ({"runs": str(rid), "metric": "nope"}, "metric"),
        ({"runs": str(rid), "group_by": "nope"}, "group_by"),
        ({"runs": "1,x"}, "runs"),
        ({}, "runs"),
        ({"runs": str(rid), "smooth": -1}, "smooth"),
        ({"runs": str(rid), "band": "wide"}, "band"),
    ):
        resp = api.get("/compare", params=params)
        assert resp.status_code == 422, (params, resp.text)
        assert resp.json()["detail"][0]["loc"] == ["query", field]
    assert api.get("/compare", params={"runs": "999999"}).status_code == 404


def test_wrong_methods_are_405(api: httpx.Client) -> None:
    assert api.put("/runs", json={}).status_code == 405
    assert api.get("/worker/claim").status_code == 405
