"""With a token: every ``/api`` call but ``/api/health`` needs ``Authorization: Bearer``, reads
included; 401 changes nothing. Without one, a non-loopback bind is refused."""

from __future__ import annotations

import signal
import subprocess
import sys
from collections.abc import Iterator
from typing import Any

import httpx
import pytest

from tests.support.records import TINY
from tests.support.server import REPO, TOKEN, LiveServer


@pytest.fixture(scope="module")
def server(store: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    s = LiveServer(tmp_path_factory.mktemp("auth"), token=TOKEN)
    s.start()
    yield s
    s.stop()


@pytest.fixture(scope="module")
def run_id(server: LiveServer) -> int:
    with server.client() as api:
        (run,) = api.post("/runs", json={"config": TINY}).json()["runs"]
    return run["id"]


def _state(server: LiveServer) -> Any:
    with server.client() as api:
        return api.get("/runs", params={"limit": 1000}).json(), api.get("/sweeps").json()


BAD_HEADERS: list[dict[str, str]] = [
    {},
    {"Authorization": "Bearer wrong"},
    {"Authorization": f"Bearer {TOKEN}x"},
    {"Authorization": f"Bearer {TOKEN[:-1]}"},
    {"Authorization": TOKEN},
    {"Authorization": f"Basic {TOKEN}"},
    {"Authorization": f"Bearer  {TOKEN}"},
    {"Authorization": f"Bearer {TOKEN}, Bearer {TOKEN}"},
]


def _mutations(rid: int) -> list[tuple[str, str, dict[str, Any]]]:
    return [
        ("POST", "/runs", {"json": {"config": TINY}}),
        ("POST", f"/runs/{rid}/cancel", {}),
        ("POST", f"/runs/{rid}/retry", {}),
        ("DELETE", f"/runs/{rid}", {}),
        ("POST", "/sweeps", {"json": {"base": TINY, "grid": {"seed": [0, 1]}}}),
        ("POST", "/sweeps/preview", {"json": {"base": TINY}}),
        ("POST", "/sweeps/1/cancel", {}),
        ("DELETE", "/sweeps/1", {}),
        ("POST", "/worker/claim", {"json": {"worker": "w"}}),
        ("POST", f"/worker/runs/{rid}/heartbeat", {"json": {"worker": "w"}}),
        ("POST", f"/worker/runs/{rid}/results", {"json": {"worker": "w", "episodes": []}}),
        ("PUT", f"/worker/runs/{rid}/checkpoint", {"params": {"episode": 1}, "content": b"x"}),
        ("GET", f"/worker/runs/{rid}/checkpoint", {}),
        ("POST", f"/worker/runs/{rid}/finish", {"json": {"worker": "w", "status": "failed"}}),
        # A body over the size limit still gets 401 first: nothing is read.
        ("POST", "/runs", {"content": b"x" * (9 * 1024 * 1024)}),
    ]


@pytest.mark.slow
@pytest.mark.parametrize("headers", BAD_HEADERS, ids=lambda h: h.get("Authorization", "none")[:16])
def test_unauthorised_calls_get_401_and_change_nothing(
    server: LiveServer, run_id: int, headers: dict[str, str]
) -> None:
    before = _state(server)
    with httpx.Client(base_url=server.url + "/api", headers=headers, timeout=30) as anon:
        for method, path, kw in _mutations(run_id):
            resp = anon.request(method, path, **kw)
            assert resp.status_code == 401, (method, path, resp.status_code, resp.text[:200])
            assert resp.headers["www-authenticate"] == "Bearer"
    assert _state(server) == before


@pytest.mark.slow
def test_with_a_token_every_api_read_needs_it(server: LiveServer) -> None:
    with server.client() as api:
        (run,) = api.post("/runs", json={"config": TINY}).json()["runs"]
        rid = run["id"]
        sweep = api.post("/sweeps", json={"base": TINY, "grid": {"seed": [0]}}).json()["sweep"]
    reads = [
        "/runs",
        f"/runs/{rid}",
        f"/runs/{rid}/metrics",
        f"/runs/{rid}/metrics.csv",
        f"/runs/{rid}/grids",
        f"/runs/{rid}/grids/0",
        "/sweeps",
        f"/sweeps/{sweep['id']}",
        f"/sweeps/{sweep['id']}/metrics.csv",
        f"/compare?runs={rid}",
        "/schema",
        "/events",
        "/nonexistent",
    ]
    with httpx.Client(base_url=server.url + "/api", timeout=30) as anon:
        for path in reads:
            resp = anon.get(path)
            assert resp.status_code == 401, (path, resp.status_code)
            assert resp.headers["www-authenticate"] == "Bearer"
        wrong = anon.get("/runs", headers={"Authorization": "Bearer nope"})
        assert wrong.status_code == 401
        health = anon.get("/health")
        assert health.status_code == 200 and health.json()["auth"] is True
    assert httpx.get(server.url + "/").status_code == 200  # the UI itself is static
    with server.client() as api:
        for path in reads[:-2]:
            assert api.get(path).status_code in (200, 404), path
        with api.stream("GET", "/events") as resp:
            assert resp.status_code == 200


def test_the_token_works(server: LiveServer, run_id: int) -> None:
    with server.client() as api:
        assert api.post("/runs", json={"config": TINY}).status_code == 201
        assert api.post("/sweeps/preview", json={"base": TINY}).json()["count"] == 1
        assert api.post("/worker/claim", json={"worker": "w"}).status_code in (200, 204)
    lower = {"Authorization": f"bearer {TOKEN}"}  # the scheme is case-insensitive
    assert httpx.post(server.url + "/api/sweeps/preview", json={}, headers=lower).status_code == 200


def _serve(tmp: Any, *args: str, token: str = "") -> subprocess.Popen[str]:
    env = {
        "PATH": "/usr/bin:/bin",
        "PYTHONPATH": str(REPO),
        "DATABASE_URL": f"sqlite:///{tmp}/e.db",
        "UGARL_DATA_DIR": str(tmp / "ck"),
        "UGARL_TOKEN": token,
    }
    return subprocess.Popen(
        [sys.executable, "-m", "ugarl.main", "serve", "--port", "0", "--workers", "0", *args],
        cwd=REPO,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


@pytest.mark.slow
def test_open_non_loopback_bind_is_refused(tmp_path: Any) -> None:
    proc = _serve(tmp_path, "--host", "0.0.0.0")
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 2
    assert "refusing to bind '0.0.0.0' without a token" in out
    assert not (tmp_path / "e.db").exists()  # refused before touching anything


@pytest.mark.slow
def test_non_loopback_bind_with_token_starts(tmp_path: Any) -> None:
    proc = _serve(tmp_path, "--host", "0.0.0.0", token="t0k3n")
    try:
        assert proc.stdout is not None
        for line in proc.stdout:
            if "serving on" in line:
                url = line.split("serving on ", 1)[1].split()[0]
                break
        else:
            pytest.fail("server did not start")
        assert "127.0.0.1" in url  # local workers reach a wildcard bind over loopback
        assert httpx.post(url + "/api/runs", json={}).status_code == 401
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.communicate(timeout=30)
    assert proc.returncode == 0


@pytest.mark.slow
def test_a_signed_recording_url_stands_in_for_the_token(server: LiveServer, run_id: int) -> None:
    """The Rerun viewer fetches the recording by URL; the signed query is its only credential."""
    from backend.signing import signed_query

    path = f"{server.url}/api/runs/{run_id}/recording.rrd"
    good = signed_query(TOKEN, run_id)
    assert httpx.get(f"{path}?{good}").status_code == 404  # past auth: no recording yet
    for query in ("", good.replace("sig=", "sig=0"), signed_query(TOKEN, run_id + 1)):
        assert httpx.get(f"{path}?{query}").status_code == 401, query
    expired = signed_query(TOKEN, run_id, now=0)
    assert httpx.get(f"{path}?{expired}").status_code == 401
    other = f"{server.url}/api/runs/{run_id}/metrics?{good}"
    assert httpx.get(other).status_code == 401  # signs this one read only
