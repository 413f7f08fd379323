"""Light reads (run list, one run, sweeps, grid index, one grid, studies list): cached
answers, one thread call per database read, a bounded queue.

Why each part (issue 21):

- *One thread call.* A read opens its session, reads, serialises and closes the session
  inside one worker-thread call, so no connection is ever held by a request that waits
  for a thread (a yield dependency's session stays open until FastAPI has validated the
  response in another thread call: with every thread blocked on the pool and every
  connection held by a request waiting for a thread, the server locked up).
- *Cached by the change counter.* An answer is kept as the JSON bytes sent, keyed by the
  request and by the version it was read at: this process's write commits
  (``Database.commits``, counted after each commit) and the change counter the event
  broadcaster last saw (writes from elsewhere). An answer about one run (the run, its
  metrics, grids, CSV) is versioned by that run alone: the commits that changed it
  (``Database.run_commits``) and its latest change the broadcaster saw, so the heartbeats
  of other runs leave it valid. Any change makes the affected keys new, so an answer is
  never older than the last commit a client was told about; a hit costs no query and no
  serialisation. Concurrent misses of one key share one read.
- *Answered before routing.* :class:`CachedReads`, the innermost middleware (after the
  Host, Origin and token checks), answers a GET whose exact path and query string a light
  read answered at the current version, without routing or validating it again.
- *Bounded.* At most ``light_reads`` reads run at once (their own threads, never the
  threads the workers' calls use); up to ``light_read_queue`` more wait up to
  ``light_read_wait_seconds``; beyond either bound a 503 with ``Retry-After``.
"""

from __future__ import annotations

import asyncio
import json
from collections import OrderedDict
from collections.abc import Callable, Hashable
from typing import Annotated, Any

import anyio
from fastapi import Depends, Request, Response
from sqlalchemy.orm import Session
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from backend.db import Database
from backend.errors import Busy
from backend.events import Broadcaster

#: Largest answer kept (a run list of 1000 runs is ~1.5 MB).
MAX_ENTRY_BYTES = 4 * 1024 * 1024

Key = tuple[Hashable, ...]
Work = Callable[[Session], Any]
Version = tuple[int, int]
Headers = list[tuple[bytes, bytes]]
#: Where a light read leaves (version, body) for :class:`CachedReads` in the ASGI scope.
SCOPE_KEY = "ugarl.light_read"


class LightReads:
    """The cache, the admission bound and the threads of the light reads (one per app)."""

    def __init__(
        self,
        db: Database,
        broadcaster: Broadcaster,
        threads: int,
        queue: int,
        wait_seconds: float,
        cache_bytes: int,
    ) -> None:
        self.db = db
        self.broadcaster = broadcaster
        self.threads = threads
        self.queue = queue
        self.wait_seconds = wait_seconds
        self.cache_bytes = cache_bytes
        self._slots = asyncio.Semaphore(threads)
        self._limiter = anyio.CapacityLimiter(threads)
        self._waiting = 0
        #: key -> (the run it is about or None, version read at, body, ASGI headers of URL keys).
        self._cache: OrderedDict[Key, tuple[int | None, Version, bytes, Headers]] = OrderedDict()
        self._bytes = 0
        self._flights: dict[tuple[Key, Version], asyncio.Future[bytes]] = {}
        #: URL -> set once the heavy read building that URL's answer is done (kept or not).
        self.heavy_flights: dict[Key, asyncio.Event] = {}
        #: Heavy answers built for the cache (``backend.api.heavy.stream``).
        self.heavy_builds = 0
        self.hits = 0
        self.misses = 0

    def version(self, run: int | None = None) -> Version:
        """What the database (or run ``run``) has been through so far (the module docstring)."""
        if run is None:
            return self.db.commits, self.broadcaster.last_rev
        return self.db.run_commits(run), self.broadcaster.run_rev(run)

    def cached(self, key: Key) -> tuple[bytes, Headers] | None:
        """The answer kept for ``key`` (body, headers) if nothing it depends on changed since."""
        entry = self._cache.get(key)
        if entry is None or entry[1] != self.version(entry[0]):
            return None
        self._cache.move_to_end(key)
        self.hits += 1
        return entry[2], entry[3]

    async def body(self, key: Key, work: Work, run: int | None = None) -> tuple[Version, bytes]:
        """``work(session)``'s result as JSON bytes and the version it was read at (of run
        ``run`` if the answer is about that run alone)."""
        version = self.version(run)  # before the read: a later commit makes this entry stale
        entry = self._cache.get(key)
        if entry is not None and entry[:2] == (run, version):
            self._cache.move_to_end(key)
            self.hits += 1
            return version, entry[2]
        flight = (key, version)
        if (shared := self._flights.get(flight)) is not None:
            try:
                return version, await asyncio.shield(shared)
            except asyncio.CancelledError:
                task = asyncio.current_task()
                if not shared.cancelled() or (task is not None and task.cancelling()):
                    raise
                # The request that was reading went away; read for this one.
        future: asyncio.Future[bytes] = asyncio.get_running_loop().create_future()
        self._flights[flight] = future
        try:
            body = await self._read(work)
        except asyncio.CancelledError:
            future.cancel()
            raise
        except BaseException as exc:
            future.set_exception(exc)
            future.exception()  # retrieved: no "never retrieved" warning without waiters
            raise
        else:
            future.set_result(body)
            self.store(key, run, version, body)
            return version, body
        finally:
            if self._flights.get(flight) is future:
                del self._flights[flight]

    async def _read(self, work: Work) -> bytes:
        self.misses += 1
        if self._slots.locked() and self._waiting >= self.queue:
            raise self._busy()
        self._waiting += 1
        try:
            async with asyncio.timeout(self.wait_seconds):
                await self._slots.acquire()
        except TimeoutError:
            raise self._busy() from None
        finally:
            self._waiting -= 1
        try:
            return await anyio.to_thread.run_sync(self._in_session, work, limiter=self._limiter)
        finally:
            self._slots.release()

    def _in_session(self, work: Work) -> bytes:
        with self.db.read() as session:
            out = work(session)
        text = out if isinstance(out, str) else json.dumps(out, allow_nan=False)
        return text.encode()

    def _busy(self) -> Busy:
        return Busy(
            f"too many reads at once (light_reads={self.threads}, "
            f"light_read_queue={self.queue}); retry shortly",
            retry_after=max(1, round(self.wait_seconds)),
        )

    def store(
        self,
        key: Key,
        run: int | None,
        version: Version,
        body: bytes,
        headers: Headers | None = None,
    ) -> None:
        if len(body) > MAX_ENTRY_BYTES or version != self.version(run):
            return  # too big, or already stale: the next request reads again anyway
        old = self._cache.pop(key, None)
        if old is not None:
            self._bytes -= len(old[2])
        self._cache[key] = (run, version, body, headers or [])
        self._bytes += len(body)
        while self._bytes > self.cache_bytes and self._cache:
            _, (_, _, dropped, _) = self._cache.popitem(last=False)
            self._bytes -= len(dropped)


class RequestReads:
    """:class:`LightReads` for one request: its answer is also kept under the request's URL."""

    def __init__(self, reads: LightReads, scope: Scope) -> None:
        self.reads = reads
        self.scope = scope

    async def answer(self, key: Key, work: Work, run: int | None = None) -> Response:
        """``work(session)``'s result as JSON, from the cache when nothing changed since
        (``run``: the answer is about that run alone)."""
        version, body = await self.reads.body(key, work, run)
        self.scope[SCOPE_KEY] = (run, version, body)
        return Response(body, media_type="application/json")

    def cached_response(self) -> Response | None:
        """The answer kept for this request's URL, if nothing changed since (a heavy read that
        waited for its slot while the same request was answered and kept)."""
        hit = self.reads.cached(url_key(self.scope))
        if hit is None:
            return None
        response = Response(hit[0])
        response.raw_headers = list(hit[1])
        return response


def url_key(scope: Scope) -> Key:
    """The cache key of a request's exact path and query string."""
    return ("url", scope["path"], scope["query_string"])


async def get_light_reads(request: Request) -> RequestReads:
    return RequestReads(request.app.state.light_reads, request.scope)


LightReadsDep = Annotated[RequestReads, Depends(get_light_reads)]


class CachedReads:
    """Answers a GET from the light-read cache by its exact URL, before routing."""

    def __init__(self, app: ASGIApp, reads: LightReads) -> None:
        self.app = app
        self.reads = reads

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["method"] != "GET":
            await self.app(scope, receive, send)
            return
        key = url_key(scope)
        if (hit := self.reads.cached(key)) is not None:
            body, headers = hit
            await send({"type": "http.response.start", "status": 200, "headers": headers})
            await send({"type": "http.response.body", "body": body})
            return
        sent: Headers | None = None

        async def watch(message: Message) -> None:
            nonlocal sent
            if message["type"] == "http.response.start" and message["status"] == 200:
                sent = list(message.get("headers", []))
            elif (
                message["type"] == "http.response.body"
                and not message.get("more_body", False)
                and sent is not None
                and (read := scope.get(SCOPE_KEY)) is not None
            ):
                # Kept before it is sent: a slow reader of a large answer would otherwise
                # leave every request that arrives meanwhile to build it again.
                run, version, body = read
                self.reads.store(key, run, version, body, sent)
            await send(message)

        await self.app(scope, receive, watch)
