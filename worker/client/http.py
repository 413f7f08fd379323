"""The HTTP connection to the API: client construction, auth headers and the retry policy.

Every call a worker makes goes through a :class:`Connection` (:func:`make_client`); how
long it waits between tries is one of the named :class:`Backoff` profiles, and what an
answer means is written once here (``docs/api.md``, "How a worker reads the answers"):

- :data:`RETRY_STATUS`: try again later (an outage, a restart, a full server);
- :data:`LOST_STATUS`: the run is not ours any more (another lease, deleted, failed);
- :data:`CREDENTIAL_STATUS` (401, 403): the worker token or the run's lease is refused.
  Before a run is held (a claim) that is final: ``ugarl worker`` exits with status 2,
  since a wrong token does not fix itself. On a held run's calls it is retried like an
  outage (a server restarted with another token is being fixed): the rows stay queued,
  and if the lease expires meanwhile the 409 that follows stops the run;
- any other 4xx: "you are wrong" (:class:`ApiRejected`), final.

:class:`Retry` applies them to uploads that must eventually arrive.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from typing import Any, Protocol

import httpx

from worker.contract.records import LEASE_HEADER

log = logging.getLogger("ugarl.worker")

#: The worker token or the run's lease is refused (see the module docstring).
CREDENTIAL_STATUS = frozenset({401, 403})
#: Status codes that mean "try again later" rather than "you are wrong" on a held run's calls.
RETRY_STATUS = CREDENTIAL_STATUS | frozenset({408, 425, 429, 500, 502, 503, 504})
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


@dataclass(frozen=True)
class Backoff:
    """A retry profile: waits from ``initial`` doubling up to ``maximum`` seconds, for at most
    ``tries`` tries (None: until the API answers or the caller gives up)."""

    initial: float
    maximum: float
    tries: int | None = None

    def waits(self) -> Iterator[float]:
        """The wait before each try after the first (ends after ``tries - 1`` waits)."""
        delay, n = self.initial, 1
        while self.tries is None or n < self.tries:
            yield delay
            delay, n = min(delay * 2, self.maximum), n + 1


#: A held run's uploads, finish and downloads: wait out an outage of any length.
HELD_RUN = Backoff(0.25, 10.0)
#: An executor's claim of the run it was started for: the API may be restarting.
CLAIM_RUN = Backoff(0.5, 8.0, tries=6)


def polling(poll: float) -> Backoff:
    """``ugarl worker``'s claims while the API is unreachable: from the poll period up to 30 s
    (or the poll period, if longer), until it answers."""
    return Backoff(poll, max(30.0, poll))


@dataclass(frozen=True)
class Connection:
    """Where the API is and what every call carries: the worker token and, for a claimed
    run, its lease. ``timeout``: the default of a call's read (connects wait 5 s)."""

    api: str
    token: str | None = None
    lease: str | None = None
    timeout: float = 30.0

    def client(self, timeout: float | None = None) -> httpx.Client:
        return make_client(self.api, self.token, timeout or self.timeout, self.lease)

    def for_run(self, lease: str | None) -> Connection:
        """The same connection carrying a claimed run's lease."""
        return replace(self, lease=lease)


class RetryStats(Protocol):
    requests: int
    failed_requests: int
    outage_seconds: float


class Retry:
    """Calls ``send`` until the API acknowledges it, waiting as ``backoff`` says between tries.

    ``aborted`` stops the waiting (raises :class:`Aborted`); a status in
    :data:`LOST_STATUS` calls ``on_lost`` and raises :class:`Aborted`; any
    other client error raises :class:`ApiRejected`. ``label`` prefixes the logs.
    """

    def __init__(
        self,
        backoff: Backoff,
        aborted: threading.Event,
        on_lost: Callable[[str], None],
        stats: RetryStats,
        label: str,
    ) -> None:
        self.backoff = backoff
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
        waits = self.backoff.waits()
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
            wait = next(waits, None)
            if wait is None:
                raise ApiRejected(f"{what}: gave up after {attempt} tries ({problem})")
            self._sleep(wait)


def error_detail(resp: httpx.Response) -> Any:
    """The ``detail`` of an error response (FastAPI), else its text."""
    try:
        return resp.json().get("detail", resp.text)
    except (ValueError, AttributeError):
        return resp.text
