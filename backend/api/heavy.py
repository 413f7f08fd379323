"""Heavy reads (metrics, CSV, full grids, compare): bounded in number, streamed, never stalled.

At most ``heavy_reads`` run at once; a further one queues up to
``heavy_read_wait_seconds`` and then gets 503 with ``Retry-After``, so many
readers cost queueing, not memory. A heavy response holds its slot until its
last byte is sent, and is streamed from pages read in short transactions (one
page in memory at a time). A reader that stops reading for ``stall_seconds``
is cut off, so it cannot hold a slot (or a page) for ever.

Pages are taken from the generator in chunks of about ``CHUNK_BYTES`` per thread call
(one thread hop and one socket write per chunk, not per page). An answer that is complete
in its first chunk and at most ``CACHE_BYTES`` (the dashboard's polls, a finished short run) is sent
as a plain response, and kept for ``api.reads.CachedReads`` at the version it was read at,
so the same poll is answered from memory until the next change.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import AsyncGenerator, Callable
from typing import Annotated, Any

import anyio
from fastapi import Depends, Request, Response
from starlette.requests import ClientDisconnect
from starlette.responses import StreamingResponse
from starlette.types import Message, Receive, Scope, Send

from backend.api.reads import RequestReads, url_key
from backend.errors import Busy
from backend.storage.results import Pages

log = logging.getLogger("ugarl.backend")

#: Bytes of pages one thread call gathers before they are sent (the first chunk: up to
#: ``CACHE_BYTES``, to know whether the answer is complete).
CHUNK_BYTES = 256 * 1024
#: Largest complete answer kept in the light-read cache (a stalled reader of a cached answer
#: holds at most this much, mostly in the kernel's socket buffer): a finished run of 2,000
#: episodes (~950 kB of metrics) fits.
CACHE_BYTES = 1024 * 1024


class HeavyReads:
    """A counting semaphore with a bounded wait (created once per app)."""

    def __init__(self, slots: int, wait_seconds: float, stall_seconds: float) -> None:
        self.slots = slots
        self.wait_seconds = wait_seconds
        self.stall_seconds = stall_seconds
        self._sem = asyncio.Semaphore(slots)

    async def acquire(self) -> Slot:
        """A slot, after queueing up to ``wait_seconds``; else :class:`Busy` (503)."""
        try:
            async with asyncio.timeout(self.wait_seconds):
                await self._sem.acquire()
        except TimeoutError:
            raise Busy(
                f"too many heavy reads at once (heavy_reads={self.slots}); retry shortly",
                retry_after=max(1, round(self.wait_seconds)),
            ) from None
        return Slot(self._sem)


class Slot:
    """One acquired slot; ``release`` is idempotent."""

    def __init__(self, sem: asyncio.Semaphore) -> None:
        self._sem: asyncio.Semaphore | None = sem

    def release(self) -> None:
        if self._sem is not None:
            self._sem.release()
            self._sem = None


async def get_heavy_reads(request: Request) -> HeavyReads:
    return request.app.state.heavy_reads


HeavyReadsDep = Annotated[HeavyReads, Depends(get_heavy_reads)]


def take(pages: Pages, size: int = CHUNK_BYTES) -> tuple[bytes, bool]:
    """The next pages up to about ``size`` bytes, and whether the generator is exhausted."""
    out: list[str] = []
    n = 0
    for page in pages:
        out.append(page)
        n += len(page)
        if n >= size:
            return "".join(out).encode(), False
    return "".join(out).encode(), True


async def pages_in_thread(pages: Pages, first: bytes) -> AsyncGenerator[bytes, None]:
    """``first``, then chunks of ``pages`` each taken in a worker thread (it reads the database)."""
    try:
        yield first
        done = False
        while not done:
            chunk, done = await anyio.to_thread.run_sync(take, pages)
            if chunk:
                yield chunk
    finally:
        pages.close()


class HeavyResponse(StreamingResponse):
    """A streamed response that holds a heavy-read slot and cuts off a stalled reader."""

    def __init__(
        self,
        pages: Pages,
        first: bytes,
        slot: Slot,
        stall_seconds: float,
        media_type: str,
        headers: dict[str, str] | None = None,
    ) -> None:
        self.pages = pages_in_thread(pages, first)
        super().__init__(self.pages, media_type=media_type, headers=headers)
        self.slot = slot
        self.stall_seconds = stall_seconds

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        async def timed_send(message: Message) -> None:
            # The server's send waits while the client's socket is full.
            with anyio.fail_after(self.stall_seconds):
                await send(message)

        try:
            await super().__call__(scope, receive, timed_send)
        except TimeoutError:
            log.warning(
                "%s %s: reader stalled for %.0f s, cut off",
                scope.get("method"),
                scope.get("path"),
                self.stall_seconds,
            )
        except ClientDisconnect:
            pass  # the reader left; nothing to send it
        finally:
            self.slot.release()
            await self.pages.aclose()


async def heavy(reads: HeavyReads, work: Callable[[], Any]) -> Any:
    """Run ``work`` (a blocking database read) in a thread while holding a slot."""
    slot = await reads.acquire()
    try:
        return await anyio.to_thread.run_sync(work)
    finally:
        slot.release()


async def stream(
    reads: HeavyReads,
    start: Callable[[], Pages],
    media_type: str,
    headers: dict[str, str] | None = None,
    cache: RequestReads | None = None,
    run: int | None = None,
) -> Response:
    """Take a slot, then ``start()`` and the first chunk in a thread (its checks may raise
    404) -> the response: streamed, or whole (and cacheable) if it fits in one chunk.

    Concurrent requests of one URL share one read: while one builds it, the others wait and
    take the kept answer (1,000 clients asking for one run's CSV cost one build, not one per
    heavy-read slot); if it was not kept (too large, or changed meanwhile) each reads its own.
    """
    if cache is None:
        return await _stream(reads, start, media_type, headers, None, run)
    key = url_key(cache.scope)
    flights = cache.reads.heavy_flights
    if (other := flights.get(key)) is not None:
        await other.wait()
        if (kept := cache.cached_response()) is not None:
            return kept
        return await _stream(reads, start, media_type, headers, cache, run)
    flight = flights[key] = asyncio.Event()
    try:
        return await _stream(reads, start, media_type, headers, cache, run)
    finally:
        if flights.get(key) is flight:
            del flights[key]
        flight.set()


async def _stream(
    reads: HeavyReads,
    start: Callable[[], Pages],
    media_type: str,
    headers: dict[str, str] | None,
    cache: RequestReads | None,
    run: int | None,
) -> Response:
    version = cache.reads.version(run) if cache is not None else None  # before reading
    slot = await reads.acquire()
    if cache is not None and (kept := cache.cached_response()) is not None:
        slot.release()  # the same request was answered and kept while this one waited
        return kept
    if cache is not None:
        cache.reads.heavy_builds += 1
    try:
        pages, first, done = await anyio.to_thread.run_sync(_first, start, CACHE_BYTES)
    except BaseException:
        slot.release()
        raise
    if not done:
        return HeavyResponse(pages, first, slot, reads.stall_seconds, media_type, headers)
    slot.release()
    response = Response(first, media_type=media_type, headers=headers)
    if cache is not None and version is not None and len(first) <= CACHE_BYTES:
        # Kept now, before it is sent, for the requests waiting on this one.
        cache.reads.store(url_key(cache.scope), run, version, first, response.raw_headers)
    return response


def _first(start: Callable[[], Pages], size: int) -> tuple[Pages, bytes, bool]:
    pages = start()
    try:
        first, done = take(pages, size)
    except BaseException:
        pages.close()
        raise
    if done:
        pages.close()
    return pages, first, done
