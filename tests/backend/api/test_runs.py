"""REST CRUD of runs: create with seeds, list with filters and paging, cancel/retry/delete,
the schema, and the served UI."""

from __future__ import annotations

import uuid

import httpx
import pytest

from tests.support.records import TINY, create_runs
from worker.contract.config import TrainConfig


def _tag() -> str:
    return uuid.uuid4().hex[:12]


def test_create_with_seeds_overrides_config_seed(api: httpx.Client) -> None:
    resp = api.post(
        "/runs",
        json={"config": {**TINY, "seed": 99, "dropout": 0.2}, "seeds": [3, 4, 5], "tags": ["a"]},
    )
    assert resp.status_code == 201, resp.text
    runs = resp.json()["runs"]
    assert [r["config"]["seed"] for r in runs] == [3, 4, 5]
    for r in runs:
        assert r["status"] == "queued"
        assert r["attempts"] == 0
        assert r["total_steps"] == TINY["steps"]
        assert r["tags"] == ["a"]
        assert r["cancel_requested"] is False
        assert r["code_version"]
        # The stored config is the full validated TrainConfig.
        assert TrainConfig.model_validate(r["config"]).dropout == 0.2
        assert set(r["config"]) == set(TrainConfig.model_fields)
    assert runs[0]["name"] == "reach_2d/mc_dropout/s3"


def test_create_without_seeds_is_one_run(api: httpx.Client) -> None:
    resp = api.post("/runs", json={"config": {**TINY, "seed": 7}, "name": "solo"})
    assert resp.status_code == 201
    (run,) = resp.json()["runs"]
    assert run["config"]["seed"] == 7
    assert run["name"] == "solo"
    assert api.get(f"/runs/{run['id']}").json() == run


def test_defaults_apply_when_config_is_empty(api: httpx.Client) -> None:
    (run,) = api.post("/runs", json={}).json()["runs"]
    assert run["config"] == TrainConfig().model_dump(mode="json")


def test_duplicate_seeds_rejected(api: httpx.Client) -> None:
    resp = api.post("/runs", json={"config": TINY, "seeds": [1, 1]})
    assert resp.status_code == 422
    assert resp.json()["detail"][0]["loc"] == ["body", "seeds"]


def test_list_filters_and_pagination(api: httpx.Client) -> None:
    tag = _tag()
    a = create_runs(api, 3, tags=[tag], config={"critic": "ensemble"})
    b = create_runs(api, 2, tags=[tag, "other"], config={"task": "reach", "critic": "nn"})
    ids = [r["id"] for r in a + b]

    page = api.get("/runs", params={"tag": tag}).json()
    assert page["total"] == 5
    assert [r["id"] for r in page["runs"]] == sorted(ids, reverse=True)  # newest first

    assert {
        r["id"] for r in api.get("/runs", params={"tag": tag, "critic": "ensemble"}).json()["runs"]
    } == {r["id"] for r in a}
    assert api.get("/runs", params={"tag": tag, "task": "reach"}).json()["total"] == 2
    assert api.get("/runs", params={"tag": tag, "status": "queued,running"}).json()["total"] == 5
    assert api.get("/runs", params={"tag": tag, "status": "failed"}).json()["total"] == 0

    first = api.get("/runs", params={"tag": tag, "limit": 2, "offset": 0}).json()
    second = api.get("/runs", params={"tag": tag, "limit": 2, "offset": 2}).json()
    third = api.get("/runs", params={"tag": tag, "limit": 2, "offset": 4}).json()
    assert first["total"] == second["total"] == third["total"] == 5
    got = [r["id"] for r in first["runs"] + second["runs"] + third["runs"]]
    assert got == sorted(ids, reverse=True)
    assert len(third["runs"]) == 1


def test_list_rejects_bad_filters(api: httpx.Client) -> None:
    for params in (
        {"status": "bogus"},
        {"limit": 0},
        {"limit": 100000},
        {"offset": -1},
        {"sweep_id": "x"},
    ):
        resp = api.get("/runs", params=params)
        assert resp.status_code == 422, (params, resp.text)
        assert resp.json()["detail"][0]["loc"][0] == "query"


def test_cancel_retry_delete_lifecycle(api: httpx.Client, shared_server) -> None:
    (run,) = create_runs(api, 1, tags=[_tag()])
    rid = run["id"]

    cancelled = api.post(f"/runs/{rid}/cancel").json()
    assert cancelled["status"] == "cancelled"
    assert cancelled["finished_at"] is not None
    assert api.post(f"/runs/{rid}/cancel").status_code == 409  # already finished

    retried = api.post(f"/runs/{rid}/retry").json()
    assert retried["status"] == "queued"
    assert retried["finished_at"] is None
    assert api.post(f"/runs/{rid}/retry").status_code == 409  # queued cannot be retried

    assert api.delete(f"/runs/{rid}").status_code == 204
    assert api.get(f"/runs/{rid}").status_code == 404
    assert api.delete(f"/runs/{rid}").status_code == 404
    assert api.post(f"/runs/{rid}/cancel").status_code == 404


def test_unknown_run_is_404(api: httpx.Client) -> None:
    for path in (
        "/runs/999999",
        "/runs/999999/metrics",
        "/runs/999999/grids",
        "/runs/999999/metrics.csv",
    ):
        assert api.get(path).status_code == 404, path


def test_schema_has_every_field_and_defaults(api: httpx.Client) -> None:
    schema = api.get("/schema").json()
    assert set(schema["properties"]) == set(TrainConfig.model_fields)
    assert schema["defaults"] == TrainConfig().model_dump(mode="json")
    assert schema["properties"]["grid_size"]["maximum"] == 128


@pytest.mark.slow
def test_ui_and_plotly_are_served(shared_server) -> None:
    index = httpx.get(shared_server.url + "/")
    assert index.status_code == 200
    assert "text/html" in index.headers["content-type"]
    plotly = httpx.get(shared_server.url + "/static/plotly.min.js")
    assert plotly.status_code == 200
    assert len(plotly.content) > 1_000_000  # the real bundle, not a stub
    assert httpx.get(shared_server.url + "/static/../backend/db.py").status_code == 404
    assert httpx.get(shared_server.url + "/static/%2e%2e/backend/db.py").status_code == 404


@pytest.mark.slow
def test_openapi_and_docs_render(shared_server) -> None:
    spec = httpx.get(shared_server.url + "/openapi.json")
    assert spec.status_code == 200
    paths = spec.json()["paths"]
    for path in (
        "/api/runs",
        "/api/compare",
        "/api/events",
        "/api/worker/claim",
        "/api/sweeps/preview",
    ):
        assert path in paths
    assert httpx.get(shared_server.url + "/docs").status_code == 200


def test_patch_renames_and_retags_and_names_bad_fields(api: httpx.Client) -> None:
    (run,) = api.post("/runs", json={"config": TINY, "tags": ["old"]}).json()["runs"]
    resp = api.patch(f"/runs/{run['id']}", json={"tags": ["study:x", "figure:y"]})
    assert resp.status_code == 200, resp.text
    assert resp.json()["tags"] == ["study:x", "figure:y"] and resp.json()["name"] == run["name"]
    assert api.get("/runs", params={"tag": "study:x"}).json()["total"] >= 1
    renamed = api.patch(f"/runs/{run['id']}", json={"name": "mine"}).json()
    assert renamed["name"] == "mine" and renamed["tags"] == ["study:x", "figure:y"]
    assert renamed["config"] == run["config"]
    for body, loc in (
        ({"tags": ["x" * 65]}, ["body", "tags", 0]),
        ({"name": ""}, ["body", "name"]),
        ({"config": {"steps": 5}}, ["body", "config"]),
    ):
        bad = api.patch(f"/runs/{run['id']}", json=body)
        assert bad.status_code == 422 and bad.json()["detail"][0]["loc"] == loc, bad.text
    assert api.patch("/runs/999999999", json={"name": "x"}).status_code == 404
