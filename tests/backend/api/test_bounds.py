"""Boundary values never give a 500 (issue 11, item 5).

Integers at or beyond 2^63 anywhere in a path, query, header or body are 422
naming the parameter; NUL bytes in names and tags are 422; bodies over the
limit are the JSON 413 also with ``Content-Length``; deeply nested or
invalid-UTF-8 JSON is 422 ``json_invalid``; CSV cells that a spreadsheet would
run as a formula are neutralised.
"""

from __future__ import annotations

import csv
import io
import json
import socket
from collections.abc import Iterator
from typing import Any

import httpx
import pytest

from tests.support.records import TINY, episode_row, eval_row
from tests.support.server import LiveServer as Server

BIG = 2**63
HUGE = 10**30
JSON = {"content-type": "application/json"}


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    s = Server(
        tmp_path_factory.mktemp("bounds"),
        env={"UGARL_MAX_JSON_BYTES": str(1024 * 1024), "UGARL_MAX_CHECKPOINT_BYTES": "100000"},
    )
    s.start()
    yield s
    s.stop()


@pytest.fixture
def api(server: Server) -> Iterator[httpx.Client]:
    with server.client() as c:
        yield c


def _count(api: httpx.Client) -> int:
    return int(api.get("/runs", params={"limit": 1}).json()["total"])


def _drain(api: httpx.Client) -> None:
    """Cancel what is queued, so the next claim gets the test's own run."""
    for run in api.get("/runs", params={"status": "queued", "limit": 1000}).json()["runs"]:
        api.post(f"/runs/{run['id']}/cancel")


def _loc_names(resp: httpx.Response) -> list[str]:
    return [str(part) for err in resp.json()["detail"] for part in err["loc"]]


def _path_calls(n: int) -> list[tuple[str, str, dict[str, Any], str]]:
    worker = {"worker": "w"}
    return [
        ("GET", f"/runs/{n}", {}, "run_id"),
        ("POST", f"/runs/{n}/cancel", {}, "run_id"),
        ("POST", f"/runs/{n}/retry", {}, "run_id"),
        ("DELETE", f"/runs/{n}", {}, "run_id"),
        ("GET", f"/runs/{n}/metrics", {}, "run_id"),
        ("GET", f"/runs/{n}/metrics.csv", {}, "run_id"),
        ("GET", f"/runs/{n}/grids", {}, "run_id"),
        ("GET", f"/runs/{n}/grids/0", {}, "run_id"),
        ("GET", f"/runs/1/grids/{n}", {}, "episode"),
        ("GET", f"/sweeps/{n}", {}, "sweep_id"),
        ("POST", f"/sweeps/{n}/cancel", {}, "sweep_id"),
        ("DELETE", f"/sweeps/{n}", {}, "sweep_id"),
        ("GET", f"/sweeps/{n}/metrics.csv", {}, "sweep_id"),
        ("POST", f"/worker/runs/{n}/heartbeat", {"json": worker}, "run_id"),
        ("POST", f"/worker/runs/{n}/results", {"json": worker}, "run_id"),
        ("POST", f"/worker/runs/{n}/finish", {"json": {**worker, "status": "failed"}}, "run_id"),
        ("GET", f"/worker/runs/{n}/checkpoint", {}, "run_id"),
        ("GET", f"/runs/{n}/recording.rrd", {}, "run_id"),
        ("POST", f"/runs/{n}/viewer", {}, "run_id"),
        ("GET", f"/worker/runs/{n}/recording", {}, "run_id"),
        (
            "PUT",
            f"/worker/runs/{n}/recording",
            {"params": {"episode": 1}, "content": b"x"},
            "run_id",
        ),
        (
            "PUT",
            f"/worker/runs/{n}/checkpoint",
            {"params": {"episode": 1}, "content": b"x"},
            "run_id",
        ),
    ]


@pytest.mark.parametrize("n", [BIG, HUGE, -BIG - 1])
def test_huge_path_ids_are_422_naming_the_parameter(api: httpx.Client, n: int) -> None:
    before = _count(api)
    for method, path, kw, name in _path_calls(n):
        resp = api.request(method, path, **kw)
        assert resp.status_code == 422, (method, path, resp.status_code, resp.text[:300])
        assert name in _loc_names(resp), (path, resp.text)
    assert _count(api) == before


@pytest.mark.parametrize("n", [BIG, HUGE])
def test_huge_query_integers_are_422_naming_the_parameter(api: httpx.Client, n: int) -> None:
    (run,) = api.post("/runs", json={"config": TINY}).json()["runs"]
    rid = run["id"]
    calls = [
        ("/runs", {"offset": n}, "offset"),
        ("/runs", {"limit": n}, "limit"),
        ("/runs", {"sweep_id": n}, "sweep_id"),
        (f"/runs/{rid}/metrics", {"since": n}, "since"),
        (f"/runs/{rid}/grids", {"since": n}, "since"),
        ("/compare", {"runs": str(n)}, "runs"),
        ("/compare", {"runs": f"{rid},{n}"}, "runs"),
        ("/compare", {"sweep_id": n}, "sweep_id"),
        ("/compare", {"runs": str(rid), "smooth": n}, "smooth"),
    ]
    for path, params, name in calls:
        resp = api.get(path, params=params)
        assert resp.status_code == 422, (path, params, resp.status_code, resp.text[:300])
        assert name in _loc_names(resp), (path, resp.text)
    resp = api.put(
        f"/worker/runs/{rid}/checkpoint", params={"episode": n, "worker": "w"}, content=b"x"
    )
    assert resp.status_code == 422 and "episode" in _loc_names(resp), resp.text


@pytest.mark.parametrize("value", [str(BIG), str(HUGE), "-1", "12x"])
def test_bad_last_event_id_is_422(server: Server, value: str) -> None:
    resp = httpx.get(server.url + "/api/events", headers={"Last-Event-ID": value}, timeout=10)
    assert resp.status_code == 422, resp.text
    assert "last-event-id" in [n.lower() for n in _loc_names(resp)]


def test_huge_body_integers_are_422_naming_the_field(api: httpx.Client) -> None:
    _drain(api)
    (run,) = api.post("/runs", json={"config": TINY}).json()["runs"]
    claimed = api.post("/worker/claim", json={"worker": "w"})
    assert claimed.status_code == 200
    rid = claimed.json()["run"]["id"]
    assert rid == run["id"]
    w = {"worker": "w"}
    calls = [
        ("heartbeat", {**w, "env_steps": BIG}, ["body", "env_steps"]),
        ("heartbeat", {**w, "episodes": HUGE}, ["body", "episodes"]),
        ("results", {**w, "episodes": [episode_row(BIG)]}, ["body", "episodes", 0, "episode"]),
        (
            "results",
            {**w, "episodes": [{**episode_row(0), "env_steps": BIG}]},
            ["body", "episodes", 0, "env_steps"],
        ),
        (
            "results",
            {**w, "episodes": [{**episode_row(0), "collisions": BIG}]},
            ["body", "episodes", 0, "collisions"],
        ),
        (
            "results",
            {**w, "evaluations": [eval_row(BIG, 0, 0, 0.5)]},
            ["body", "evaluations", 0, "epoch"],
        ),
        (
            "results",
            {**w, "evaluations": [eval_row(0, BIG, 0, 0.5)]},
            ["body", "evaluations", 0, "episode"],
        ),
        (
            "results",
            {
                **w,
                "grids": [
                    {"episode": BIG, "shape": [1, 1], "extent": [0, 1, 0, 1], "values": [0.0]}
                ],
            },
            ["body", "grids", 0, "episode"],
        ),
        ("results", {**w, "episodes": [episode_row(0, extra=BIG)]}, None),
    ]
    for kind, body, loc in calls:
        resp = api.post(f"/worker/runs/{rid}/{kind}", json=body)
        if loc is None:  # a further key keeps any JSON number: stored, not a 500
            assert resp.status_code == 200, resp.text
            continue
        assert resp.status_code == 422, (kind, body, resp.status_code, resp.text[:300])
        assert loc in [e["loc"] for e in resp.json()["detail"]], resp.text
    metrics = api.get(f"/runs/{rid}/metrics").json()
    assert metrics["episodes"][0]["extra"] == BIG
    assert api.get(f"/runs/{rid}").json()["episodes"] == 1
    api.post(f"/worker/runs/{rid}/finish", json={**w, "status": "failed"})


@pytest.mark.parametrize(
    ("path", "body", "loc"),
    [
        ("/runs", {"config": TINY, "name": "a\x00b"}, ["body", "name"]),
        ("/runs", {"config": TINY, "tags": ["ok", "x\x00"]}, ["body", "tags", 1]),
        ("/sweeps", {"base": TINY, "name": "\x00"}, ["body", "name"]),
        ("/sweeps", {"base": TINY, "tags": ["\x00y"]}, ["body", "tags", 0]),
        ("/sweeps/preview", {"base": TINY, "tags": ["a\x00"]}, ["body", "tags", 0]),
        ("/worker/claim", {"worker": "w\x00"}, ["body", "worker"]),
    ],
)
def test_nul_bytes_in_names_and_tags_are_422(
    api: httpx.Client, path: str, body: dict[str, Any], loc: list[Any]
) -> None:
    before = _count(api)
    resp = api.post(path, json=body)
    assert resp.status_code == 422, resp.text
    assert loc in [e["loc"] for e in resp.json()["detail"]], resp.text
    assert _count(api) == before
    for query in ({"q": "a\x00"}, {"tag": "x\x00"}):
        resp = api.get("/runs", params=query)
        assert resp.status_code == 422, resp.text
        assert next(iter(query)) in _loc_names(resp)


def _raw(server: Server, method: str, path: str, head: bytes, body: bytes) -> tuple[int, bytes]:
    """Send a request by hand (so the Content-Length may say what the test wants)."""
    url = httpx.URL(server.url)
    with socket.create_connection((url.host, url.port), timeout=30) as s:
        start = f"{method} {path} HTTP/1.1\r\nHost: {url.host}:{url.port}\r\n"
        s.sendall(start.encode() + b"Connection: close\r\n" + head + b"\r\n" + body)
        data = b""
        while chunk := s.recv(65536):
            data += chunk
    status = int(data.split(b" ", 2)[1])
    return status, data.split(b"\r\n\r\n", 1)[1]


def test_bodies_over_the_limit_are_the_json_413(server: Server, api: httpx.Client) -> None:
    before = _count(api)
    limit = 1024 * 1024
    # Announced by Content-Length: refused before the body is read.
    status, body = _raw(
        server,
        "POST",
        "/api/runs",
        f"Content-Type: application/json\r\nContent-Length: {limit + 1}\r\n".encode(),
        b"{",
    )
    assert status == 413
    assert "max_json_bytes" in json.loads(body)["detail"]
    # Sent in full with a Content-Length, and streamed without one.
    big = b'{"config": {}, "name": "' + b"x" * limit + b'"}'
    resp = api.post("/runs", content=big, headers=JSON)
    assert resp.status_code == 413 and "max_json_bytes" in resp.json()["detail"]
    resp = api.post("/runs", content=iter([big[:1000], big[1000:]]), headers=JSON)
    assert resp.status_code == 413 and "max_json_bytes" in resp.json()["detail"]
    # Checkpoint uploads have their own limit, checked before anything else.
    status, body = _raw(
        server,
        "PUT",
        "/api/worker/runs/1/checkpoint?episode=1&worker=w",
        b"Content-Type: application/octet-stream\r\nContent-Length: 100001\r\n",
        b"",
    )
    assert status == 413
    assert "max_checkpoint_bytes" in json.loads(body)["detail"]
    assert _count(api) == before


@pytest.mark.parametrize(
    "body",
    [
        b'{"config": ' + b"[" * 100_000 + b"]" * 100_000 + b"}",
        b'{"config": {"task": "reach_2d", "note": "\xff\xfe"}}',
        b'{"config": {"task": "reach_\xc3"}}',
        b'{"name": "\xed\xa0\x80"}',  # an encoded UTF-16 surrogate is not UTF-8
    ],
    ids=["nested", "invalid-utf8", "truncated-utf8", "surrogate"],
)
def test_deep_or_non_utf8_json_is_422_json_invalid(api: httpx.Client, body: bytes) -> None:
    before = _count(api)
    for path in ("/runs", "/sweeps", "/sweeps/preview", "/worker/claim"):
        resp = api.post(path, content=body, headers=JSON)
        assert resp.status_code == 422, (path, resp.status_code, resp.text[:300])
        (err,) = resp.json()["detail"]
        assert err["type"] == "json_invalid" and err["loc"][0] == "body", resp.text
    assert _count(api) == before


FORMULAS = ['=HYPERLINK("http://x","y")', "+1+1", "-2+3", "@SUM(A1)", "=1", "\t=1", "\r=1"]


def test_csv_exports_neutralise_formula_cells(api: httpx.Client) -> None:
    _drain(api)
    sweep = api.post(
        "/sweeps", json={"base": TINY, "grid": {"seed": [0]}, "name": "=cmd|' /C calc'!A0"}
    ).json()
    rid = sweep["runs"][0]["id"]
    claimed = api.post("/worker/claim", json={"worker": "csv"}).json()
    assert claimed["run"]["id"] == rid
    episodes = [episode_row(i, note=f) for i, f in enumerate(FORMULAS)]
    episodes.append(episode_row(len(FORMULAS), note="plain", actor_loss=-1.5))
    resp = api.post(
        f"/worker/runs/{rid}/results",
        json={
            "worker": "csv",
            "episodes": episodes,
            "evaluations": [{**eval_row(0, 1, 50, 0.5), "note": "=2"}],
        },
    )
    assert resp.status_code == 200, resp.text
    api.post(f"/worker/runs/{rid}/finish", json={"worker": "csv", "status": "succeeded"})

    def rows(path: str, **params: Any) -> list[dict[str, str]]:
        resp = api.get(path, params=params)
        assert resp.status_code == 200, resp.text
        return list(csv.DictReader(io.StringIO(resp.text, newline="")))

    for table in (
        rows(f"/runs/{rid}/metrics.csv"),
        rows(f"/sweeps/{sweep['sweep']['id']}/metrics.csv"),
    ):
        notes = [r["note"] for r in table]
        assert notes[: len(FORMULAS)] == ["'" + f for f in FORMULAS]
        assert notes[-1] == "plain"
        assert table[-1]["actor_loss"] == "-1.5"  # numbers stay numbers
        assert table[0]["return"] == "-50.0"
    (sweep_row, *_) = rows(f"/sweeps/{sweep['sweep']['id']}/metrics.csv")
    assert sweep_row["run_name"].startswith("'=")
    (ev,) = rows(f"/runs/{rid}/metrics.csv", kind="evaluations")
    assert ev["note"] == "'=2"


@pytest.mark.parametrize("spec", [f"0:{HUGE}", "0:1000000000", f"{-BIG}:{BIG}:1"])
def test_huge_ranges_are_422_before_they_are_built(api: httpx.Client, spec: str) -> None:
    """A range is counted before it is expanded: ``0:10**30`` is no 500 and no 10^30-long list."""
    before = _count(api)
    for path in ("/sweeps/preview", "/sweeps"):
        resp = api.post(path, json={"base": TINY, "grid": {"seed": spec}}, timeout=30)
        assert resp.status_code == 422, (path, resp.status_code, resp.text[:300])
        assert ["body", "grid", "seed"] in [e["loc"] for e in resp.json()["detail"]], resp.text
    resp = api.get("/studies/smoke", params={"seeds": spec}, timeout=30)
    assert resp.status_code == 422, resp.text[:300]
    assert "seeds" in _loc_names(resp)
    assert _count(api) == before
