"""No cross-site or DNS-rebinding writes, with or without a token (issue 11, item 4).

The Host header must name this server; a browser's mutating request must be
same-origin (``Origin`` / ``Sec-Fetch-Site``); JSON endpoints take only
``Content-Type: application/json``. (With a token every ``/api`` route but
``/api/health`` needs it, reads included: ``test_auth.py``.)
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import httpx
import pytest

from tests.support.records import TINY
from tests.support.server import LiveServer as Server

StartServer = Callable[..., Server]


@pytest.fixture(scope="module")
def open_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    s = Server(tmp_path_factory.mktemp("origins"), env={"UGARL_ALLOWED_HOSTS": "lab.example"})
    s.start()
    yield s
    s.stop()


def _port(server: Server) -> int:
    return httpx.URL(server.url).port or 80


def _runs(server: Server) -> list[dict[str, Any]]:
    with server.client() as api:
        return api.get("/runs", params={"limit": 1000}).json()["runs"]


def _queued(server: Server) -> int:
    with server.client() as api:
        (run,) = api.post("/runs", json={"config": TINY}).json()["runs"]
    return int(run["id"])


@pytest.mark.parametrize(
    "host", ["attacker.example", "attacker.example:{port}", "127.0.0.1.nip.io:{port}", "", "lab"]
)
def test_a_foreign_host_header_is_refused(open_server: Server, host: str) -> None:
    """DNS rebinding: a page of attacker.example resolved to 127.0.0.1 sends its own Host."""
    before = _runs(open_server)
    header = {"Host": host.format(port=_port(open_server))}
    with httpx.Client(base_url=open_server.url, headers=header, timeout=30) as c:
        resp = c.post("/api/runs", json={"config": TINY})
        assert resp.status_code == 400, resp.text
        assert "host" in resp.json()["detail"].lower()
        assert c.get("/api/runs").status_code == 400
        assert c.get("/").status_code == 400
    assert _runs(open_server) == before


@pytest.mark.parametrize(
    "host",
    ["127.0.0.1:{port}", "localhost:{port}", "[::1]:{port}", "LOCALHOST", "lab.example:{port}"],
)
def test_loopback_names_and_allowed_hosts_are_accepted(open_server: Server, host: str) -> None:
    header = {"Host": host.format(port=_port(open_server))}
    with httpx.Client(base_url=open_server.url, headers=header, timeout=30) as c:
        assert c.post("/api/runs", json={"config": TINY}).status_code == 201
        assert c.get("/").status_code == 200


def _cross_site(server: Server, rid: int) -> list[tuple[str, str, dict[str, Any]]]:
    return [
        ("POST", f"/api/runs/{rid}/cancel", {}),
        (
            "POST",
            f"/api/runs/{rid}/cancel",
            {"content": b"", "headers": {"content-type": "text/plain"}},
        ),
        ("DELETE", f"/api/runs/{rid}", {}),
        ("POST", "/api/runs", {"json": {"config": TINY}}),
        ("POST", "/api/sweeps", {"json": {"base": TINY, "grid": {"seed": [0, 1]}}}),
    ]


@pytest.mark.parametrize(
    "headers",
    [
        {"Origin": "http://attacker.example"},
        {"Origin": "null"},
        {"Origin": "http://127.0.0.1:1"},  # another local web app is another origin
        {"Origin": "http://attacker.example", "Sec-Fetch-Site": "same-origin"},
        {"Sec-Fetch-Site": "cross-site"},
        {"Sec-Fetch-Site": "same-site"},
    ],
    ids=lambda h: ",".join(f"{k}={v}" for k, v in h.items()),
)
def test_cross_origin_mutations_are_refused(open_server: Server, headers: dict[str, str]) -> None:
    """What ``fetch(url, {method: "POST", mode: "no-cors"})`` from another page sends."""
    rid = _queued(open_server)
    before = _runs(open_server)
    with httpx.Client(base_url=open_server.url, headers=headers, timeout=30) as c:
        for method, path, kw in _cross_site(open_server, rid):
            resp = c.request(method, path, **kw)
            assert resp.status_code == 403, (method, path, resp.status_code, resp.text)
            assert "origin" in resp.json()["detail"].lower()
    assert _runs(open_server) == before


def test_same_origin_browser_mutations_work(open_server: Server) -> None:
    rid = _queued(open_server)
    own = {"Origin": open_server.url, "Sec-Fetch-Site": "same-origin"}
    with httpx.Client(base_url=open_server.url, headers=own, timeout=30) as c:
        assert c.post(f"/api/runs/{rid}/cancel").json()["status"] == "cancelled"
        assert c.delete(f"/api/runs/{rid}").status_code == 204
        # Reads from anywhere stay readable only by the same origin (no CORS headers).
        resp = c.get("/api/runs", headers={"Origin": "http://attacker.example"})
        assert resp.status_code == 200
        assert "access-control-allow-origin" not in resp.headers


@pytest.mark.parametrize(
    ("path", "content_type"),
    [
        ("/api/runs", "text/plain"),
        ("/api/runs", "application/x-www-form-urlencoded"),
        ("/api/runs", "multipart/form-data; boundary=x"),
        ("/api/runs", None),
        ("/api/sweeps/preview", "text/plain;charset=UTF-8"),
        ("/api/runs/{rid}/cancel", "text/plain"),
    ],
)
def test_json_endpoints_require_a_json_content_type(
    open_server: Server, path: str, content_type: str | None
) -> None:
    rid = _queued(open_server)
    before = _runs(open_server)
    headers = {} if content_type is None else {"content-type": content_type}
    body = b'{"config": {"task": "reach_2d", "steps": 500}}'
    with httpx.Client(base_url=open_server.url, timeout=30) as c:
        resp = c.post(path.format(rid=rid), content=body, headers=headers)
    assert resp.status_code == 415, resp.text
    assert "application/json" in resp.json()["detail"]
    assert _runs(open_server) == before


def test_json_content_type_with_parameters_and_bodyless_actions_work(open_server: Server) -> None:
    rid = _queued(open_server)
    with httpx.Client(base_url=open_server.url, timeout=30) as c:
        resp = c.post(
            "/api/runs",
            content=b'{"config": {"task": "reach_2d", "steps": 500}}',
            headers={"content-type": "application/json; charset=utf-8"},
        )
        assert resp.status_code == 201, resp.text
        # curl -X POST .../cancel: no body, no content type
        assert c.post(f"/api/runs/{rid}/cancel").status_code == 200
