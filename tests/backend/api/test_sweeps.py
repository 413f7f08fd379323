"""Sweeps: grid expansion over any config fields, the run limit, validation, lifecycle, CSV."""

from __future__ import annotations

import csv
import io
import itertools
from collections.abc import Iterator

import httpx
import pytest

from tests.support.records import TINY
from tests.support.server import LiveServer


@pytest.fixture(scope="module")
def server(store: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    # A small limit keeps the over-the-limit test cheap.
    s = LiveServer(tmp_path_factory.mktemp("sweeps"), env={"UGARL_MAX_SWEEP_RUNS": "24"})
    s.start()
    yield s
    s.stop()


@pytest.fixture
def api(server: LiveServer) -> Iterator[httpx.Client]:
    with server.client() as client:
        yield client


GRID = {"critic": ["nn", "mc_dropout"], "dropout": [0.1, 0.2, 0.3], "seed": [0, 1]}


def test_sweep_creates_every_combination(api: httpx.Client) -> None:
    resp = api.post("/sweeps", json={"base": TINY, "grid": GRID, "name": "abl", "tags": ["t"]})
    assert resp.status_code == 201, resp.text
    body = resp.json()
    runs = body["runs"]
    assert len(runs) == 12
    got = {(r["config"]["critic"], r["config"]["dropout"], r["config"]["seed"]) for r in runs}
    assert got == set(itertools.product(*GRID.values()))
    assert all(r["config"]["steps"] == TINY["steps"] for r in runs)  # base kept
    assert all(r["sweep_id"] == body["sweep"]["id"] and r["tags"] == ["t"] for r in runs)
    assert runs[0]["name"] == "abl/critic=nn/dropout=0.1/s0"
    assert body["sweep"]["grid"] == GRID and body["sweep"]["counts"]["queued"] == 12
    # nn's goal selection defaults to uniform, the Bayesian critics keep argmax.
    assert {r["config"]["critic"]: r["config"]["goal_selection"] for r in runs} == {
        "nn": "uniform",
        "mc_dropout": "argmax",
    }


def test_preview_counts_without_creating(api: httpx.Client) -> None:
    before = api.get("/runs", params={"limit": 1}).json()["total"]
    assert api.post("/sweeps/preview", json={"base": TINY, "grid": GRID}).json()["count"] == 12
    assert api.post("/sweeps/preview", json={"base": TINY}).json()["count"] == 1
    assert api.get("/runs", params={"limit": 1}).json()["total"] == before


def test_grid_over_tuple_and_optional_fields(api: httpx.Client) -> None:
    grid = {"obstacle_pos": [[1.3, 0.9, 0.5], [1.25, 0.85, 0.5]], "planar_height": [None, 0.5]}
    runs = api.post(
        "/sweeps", json={"base": {**TINY, "task": "reach_obstacle_2d"}, "grid": grid}
    ).json()["runs"]
    assert len(runs) == 4
    assert {tuple(r["config"]["obstacle_pos"]) for r in runs} == {
        (1.3, 0.9, 0.5),
        (1.25, 0.85, 0.5),
    }


def test_over_the_limit_is_422_with_a_clear_message(api: httpx.Client) -> None:
    before = api.get("/runs", params={"limit": 1}).json()["total"]
    grid = {"seed": list(range(5)), "hidden": [32, 64, 128, 256, 512]}  # 25 > 24
    for path in ("/sweeps", "/sweeps/preview"):
        resp = api.post(path, json={"base": TINY, "grid": grid})
        assert resp.status_code == 422
        (err,) = resp.json()["detail"]
        assert err["loc"] == ["body", "grid"]
        assert "25 combinations" in err["msg"] and "max_sweep_runs=24" in err["msg"]
    assert (
        api.post(
            "/sweeps/preview", json={"base": TINY, "grid": {**grid, "seed": [0, 1, 2, 3]}}
        ).json()["count"]
        == 20
    )
    assert api.get("/runs", params={"limit": 1}).json()["total"] == before


@pytest.mark.parametrize(
    ("body", "loc", "text"),
    [
        ({"grid": {"dropuot": [0.1]}}, ["body", "grid", "dropuot"], "unknown config field"),
        ({"grid": {"dropout": []}}, ["body", "grid", "dropout"], "at least one"),
        ({"grid": {"dropout": [0.1, 0.1]}}, ["body", "grid", "dropout"], "duplicate"),
        ({"grid": {"dropout": 0.1}}, ["body", "grid", "dropout"], ""),
        ({"grid": {"dropout": [0.1, 2.0]}}, ["body", "grid", "dropout"], "dropout"),
        ({"grid": {"grid_size": [16, 4096]}}, ["body", "grid", "grid_size"], "128"),
        ({"base": {"nope": 1}}, ["body", "base", "nope"], ""),
        ({"base": {"hidden": "x"}, "grid": {"seed": [0]}}, ["body", "base", "hidden"], ""),
        # Valid alone, invalid in combination: names the field and the combination.
        (
            {"base": {"goal_selection": "argmax"}, "grid": {"critic": ["mc_dropout", "nn"]}},
            ["body", "base", "goal_selection"],
            '"critic": "nn"',
        ),
        (
            {"base": {"ucb_rho": 1.0}, "grid": {"critic": ["nn"]}},
            ["body", "base", "ucb_rho"],
            "eq. 11",
        ),
        ({"grid": {"dropout": [0.1]}, "extra": 1}, ["body", "extra"], ""),
    ],
)
def test_bad_sweeps_name_the_field(api: httpx.Client, body: dict, loc: list, text: str) -> None:
    before = api.get("/sweeps").json()
    resp = api.post("/sweeps", json={"base": TINY, **body} if "base" not in body else body)
    assert resp.status_code == 422, resp.text
    errors = resp.json()["detail"]
    assert any(e["loc"][: len(loc)] == loc and text in e["msg"] for e in errors), errors
    assert api.get("/sweeps").json() == before


def test_nan_in_a_grid_is_rejected(api: httpx.Client) -> None:
    resp = api.post(
        "/sweeps",
        content=b'{"grid": {"dropout": [0.1, NaN]}}',
        headers={"content-type": "application/json"},
    )
    assert resp.status_code == 422
    assert resp.json()["detail"][0]["loc"][:3] == ["body", "grid", "dropout"]


def test_list_get_cancel_delete(api: httpx.Client, server: LiveServer) -> None:
    sweep = api.post(
        "/sweeps", json={"base": TINY, "grid": {"seed": [0, 1, 2]}, "name": "life"}
    ).json()
    sid = sweep["sweep"]["id"]
    listed = {s["id"]: s for s in api.get("/sweeps").json()["sweeps"]}
    assert listed[sid]["name"] == "life" and listed[sid]["total"] == 3

    # One run is claimed, so cancelling requests its stop and cancels the rest at once.
    claimed = api.post("/worker/claim", json={"worker": "w"}).json()["run"]
    full = api.get(f"/sweeps/{sid}").json()
    assert [r["id"] for r in full["runs"]] == sorted(r["id"] for r in sweep["runs"])
    cancelled = api.post(f"/sweeps/{sid}/cancel").json()["runs"]
    assert len(cancelled) == 3
    if claimed["sweep_id"] == sid:
        counts = api.get(f"/sweeps/{sid}").json()["counts"]
        assert counts["cancelled"] == 2 and counts["running"] == 1
    assert api.get(f"/sweeps/{sid}/metrics.csv").status_code == 200

    assert api.delete(f"/sweeps/{sid}").status_code == 204
    assert api.get(f"/sweeps/{sid}").status_code == 404
    for r in sweep["runs"]:
        assert api.get(f"/runs/{r['id']}").status_code == 404
    assert api.delete(f"/sweeps/{sid}").status_code == 404


def test_metrics_csv(api: httpx.Client) -> None:
    sweep = api.post("/sweeps", json={"base": TINY, "grid": {"dropout": [0.1, 0.2]}}).json()
    # Drain older queued runs so the claims below get this sweep's runs.
    for run in api.get("/runs", params={"status": "queued", "limit": 1000}).json()["runs"]:
        if run["sweep_id"] != sweep["sweep"]["id"]:
            api.post(f"/runs/{run['id']}/cancel")
    for _ in sweep["runs"]:
        run = api.post("/worker/claim", json={"worker": "w"}).json()["run"]
        rows = [
            {"episode": e, "env_steps": 50 * (e + 1), "success": 1.0, "goal": [1, 2, 3]}
            for e in range(3)
        ]
        api.post(f"/worker/runs/{run['id']}/results", json={"worker": "w", "episodes": rows})
    rid = sweep["runs"][0]["id"]
    text = api.get(f"/runs/{rid}/metrics.csv").text
    rows = list(csv.DictReader(io.StringIO(text)))
    assert [r["episode"] for r in rows] == ["0", "1", "2"]
    assert rows[0]["goal"] == "[1, 2, 3]"
    resp = api.get(f"/sweeps/{sweep['sweep']['id']}/metrics.csv")
    assert resp.headers["content-type"].startswith("text/csv")
    rows = list(csv.DictReader(io.StringIO(resp.text)))
    assert len(rows) == 6
    assert list(rows[0])[:4] == ["run_id", "run_name", "seed", "dropout"]
    assert {r["dropout"] for r in rows} == {"0.1", "0.2"}
