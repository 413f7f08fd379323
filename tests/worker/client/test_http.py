"""The retry policy: which answers are retried, which mean 'not ours any more', which are final."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import httpx
import pytest

from worker.client.http import (
    Aborted,
    ApiRejected,
    Backoff,
    Retry,
    api_base,
    auth_headers,
    make_client,
)


@dataclass
class Stats:
    requests: int = 0
    failed_requests: int = 0
    outage_seconds: float = 0.0


def answers(*items: int | Exception):
    """A ``send`` that answers with these status codes (or raises these errors) in turn."""
    request = httpx.Request("POST", "http://api.invalid/api/x")
    queue = list(items)

    def send() -> httpx.Response:
        item = queue.pop(0)
        if isinstance(item, Exception):
            raise item
        return httpx.Response(item, request=request, text=f"status {item}")

    return send


def policy(lost: list[str] | None = None, aborted: threading.Event | None = None):
    stats = Stats()
    retry = Retry(
        Backoff(0.01, 0.04),
        aborted or threading.Event(),
        (lost if lost is not None else []).append,
        stats,
        "run 1",
    )
    return retry, stats


def test_transient_failures_are_retried_with_capped_backoff() -> None:
    retry, stats = policy()
    err = httpx.ConnectError("refused")
    t = time.monotonic()
    resp = retry(answers(err, 503, 429, err, 500, 200), "upload")
    assert resp.status_code == 200
    assert stats.requests == 6 and stats.failed_requests == 5
    # Delays 0.01, 0.02, 0.04, 0.04, 0.04: doubling, capped at the maximum.
    assert time.monotonic() - t >= 0.15
    assert stats.outage_seconds > 0


def test_lost_status_reports_and_aborts() -> None:
    lost: list[str] = []
    retry, _ = policy(lost)
    with pytest.raises(Aborted):
        retry(answers(409), "upload")
    assert lost and "HTTP 409" in lost[0]


def test_client_errors_are_final() -> None:
    retry, stats = policy()
    with pytest.raises(ApiRejected, match="upload: HTTP 422: status 422"):
        retry(answers(422), "upload")
    assert stats.requests == 1


def test_accepted_statuses_return_and_abort_stops_waiting() -> None:
    retry, _ = policy()
    assert retry(answers(404), "download", accept=frozenset({404})).status_code == 404
    aborted = threading.Event()
    retry, _ = policy(aborted=aborted)
    threading.Timer(0.05, aborted.set).start()
    with pytest.raises(Aborted):
        retry(answers(*[503] * 1000), "upload")


def test_client_construction() -> None:
    assert api_base("http://h:1") == api_base("http://h:1/api/") == "http://h:1/api"
    assert auth_headers(None) == {} and auth_headers("t") == {"Authorization": "Bearer t"}
    with make_client("http://127.0.0.1:9", "secret") as client:
        assert str(client.base_url) == "http://127.0.0.1:9/api/"
        assert client.headers["Authorization"] == "Bearer secret"
