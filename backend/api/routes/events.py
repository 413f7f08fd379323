"""``GET /api/events``: server-sent events of run changes."""

from __future__ import annotations

from collections.abc import AsyncIterator
from typing import Annotated

import anyio
from fastapi import APIRouter, Header
from fastapi.sse import EventSourceResponse, ServerSentEvent

from backend.api.deps import BroadcasterDep
from backend.events import CLOSE
from backend.schemas.common import Count

router = APIRouter(tags=["events"])

#: Browsers reconnect after this many milliseconds when the stream drops.
RETRY_MS = 2000


@router.get("/events", response_class=EventSourceResponse)
async def events(
    broadcaster: BroadcasterDep,
    last_event_id: Annotated[Count | None, Header()] = None,
) -> AsyncIterator[ServerSentEvent]:
    """``event: run`` (data: the run object, id: its change counter) whenever a run changes;
    ``event: run_deleted`` (data: ``{"id": n}``) when one is deleted.

    With ``Last-Event-ID`` (sent by a reconnecting browser) every run changed
    since that id comes first.
    """
    sub = broadcaster.subscribe()
    try:
        yield ServerSentEvent(comment="connected", retry=RETRY_MS)
        seen = 0
        if last_event_id is not None:
            seen = last_event_id
            shared = broadcaster.catch_up(seen)
            if shared is not None:
                for ev in shared:
                    seen = max(seen, ev.rev or 0)
                    yield ServerSentEvent(raw_data=ev.data, event=ev.event, id=str(ev.rev))
            else:  # older than the feed: read what it has not seen from the database
                while batch := await anyio.to_thread.run_sync(broadcaster.changes_since, seen):
                    for ev in batch:
                        seen = max(seen, ev.rev or 0)
                        yield ServerSentEvent(raw_data=ev.data, event=ev.event, id=str(ev.rev))
        while not sub.overflowed and not broadcaster.closing:
            ev = await sub.queue.get()
            if ev is CLOSE:
                break
            if ev.rev is not None and ev.rev <= seen:
                continue  # already sent by the catch-up above
            yield ServerSentEvent(
                raw_data=ev.data, event=ev.event, id=None if ev.rev is None else str(ev.rev)
            )
    finally:
        broadcaster.unsubscribe(sub)
