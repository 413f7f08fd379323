"""The HTTP connection to the API: client construction, auth headers and the retry policy.

Every call a worker makes goes through :func:`make_client`; uploads that must
eventually arrive go through :class:`Retry`, which waits out API outages with
capped exponential backoff and tells apart "try again later", "the run is not
ours any more" and "you are wrong" (``docs/api.md``).
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
from collections.abc import Callable
from typing import Any, Protocol

import httpx

from worker.contract.records import LEASE_HEADER

log = logging.getLogger("ugarl.worker")

#: Status codes that mean "try again later" rather than "you are wrong".
RETRY_STATUS = frozenset({401, 403, 408, 425, 429, 500, 502, 503, 504})
#: Status codes on a worker endpoint that mean the run is no longer ours
#: (another worker holds the lease, or the run was deleted).
LOST_STATUS = frozenset({404, 409, 410})


class ApiRejected(RuntimeError):
    """The API refused an upload for a reason retrying cannot fix (e.g. 422)."""


class Aborted(Exception):
    """The caller gave up (aborted, or the run is lost) while waiting for the API."""


def worker_id() -> str:
    """``host:pid``: unique per process and readable in the UI and the logs."""
    return f"{socket.gethostname()}:{os.getpid()}"


def auth_headers(token: str | None) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"} if token else {}


def api_base(api: str) -> str:
    """The API root ``http://host:port`` (with or without ``/api``) as ``.../api``."""
    base = api.rstrip("/")
    return base if base.endswith("/api") else base + "/api"


def make_client(
    api: str, token: str | None, timeout: float = 30.0, lease: str | None = None
) -> httpx.Client:
    """An HTTP client for the API root ``api`` (``http://host:port``, with or without ``/api``).

    ``lease``: the lease token of a claimed run, sent with every call (the server refuses
    calls on the run without it).
    """
    base = api_base(api)
    headers = auth_headers(token)
    if lease:
        headers[LEASE_HEADER] = lease
    return httpx.Client(
        base_url=base,
        headers=headers,
        timeout=httpx.Timeout(timeout, connect=5.0),
        # The API is local or on a LAN; proxies from the environment would
        # only get in the way (and cannot reach 127.0.0.1).
        trust_env=False,
        # Loading the CA bundle costs CPU per client; a plain-http API never
        # does TLS (redirects are not followed), so skip it there.
        verify=not base.startswith("http://"),
    )


class RetryStats(Protocol):
    requests: int
    failed_requests: int
    outage_seconds: float


class Retry:
    """Calls ``send`` until the API acknowledges it, with backoff from ``initial`` to ``maximum``.

    ``aborted`` stops the waiting (raises :class:`Aborted`); a status in
    :data:`LOST_STATUS` calls ``on_lost`` and raises :class:`Aborted`; any
    other client error raises :class:`ApiRejected`. ``label`` prefixes the logs.
    """

    def __init__(
        self,
        initial: float,
        maximum: float,
        aborted: threading.Event,
        on_lost: Callable[[str], None],
        stats: RetryStats,
        label: str,
    ) -> None:
        self.initial = initial
        self.maximum = maximum
        self.aborted = aborted
        self.on_lost = on_lost
        self.stats = stats
        self.label = label
        self._down_since: float | None = None

    def _sleep(self, seconds: float) -> None:
        if self.aborted.wait(seconds):
            raise Aborted

    def __call__(
        self,
        send: Callable[[], httpx.Response],
        what: str,
        accept: frozenset[int] = frozenset(),
    ) -> httpx.Response:
        """``send()``'s response once it succeeded (or its status is in ``accept``)."""
        delay = self.initial
        attempt = 0
        while True:
            if self.aborted.is_set():
                raise Aborted
            attempt += 1
            self.stats.requests += 1
            try:
                resp = send()
            except httpx.TransportError as exc:
                problem = f"{type(exc).__name__}: {exc}"
            else:
                if resp.status_code < 400 or resp.status_code in accept:
                    if self._down_since is not None:
                        down = time.monotonic() - self._down_since
                        self.stats.outage_seconds += down
                        log.info("%s: API reachable again after %.1f s", self.label, down)
                        self._down_since = None
                    return resp
                if resp.status_code in LOST_STATUS:
                    self.on_lost(f"{what}: HTTP {resp.status_code} {resp.text[:200]}")
                    raise Aborted
                if resp.status_code not in RETRY_STATUS:
                    raise ApiRejected(f"{what}: HTTP {resp.status_code}: {resp.text[:2000]}")
                problem = f"HTTP {resp.status_code}: {resp.text[:200]}"
            self.stats.failed_requests += 1
            if self._down_since is None:
                self._down_since = time.monotonic()
                log.warning("%s: %s failed (%s); retrying with backoff", self.label, what, problem)
            else:
                log.debug("%s: %s attempt %d failed (%s)", self.label, what, attempt, problem)
            self._sleep(delay)
            delay = min(delay * 2, self.maximum)


def error_detail(resp: httpx.Response) -> Any:
    """The ``detail`` of an error response (FastAPI), else its text."""
    try:
        return resp.json().get("detail", resp.text)
    except (ValueError, AttributeError):
        return resp.text
