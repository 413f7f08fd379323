"""Request bodies streamed to a file in a run's folder (checkpoints, recordings)."""

from __future__ import annotations

import hashlib
import uuid
from dataclasses import dataclass
from pathlib import Path

import anyio
from fastapi import Request

from backend.errors import Invalid


@dataclass
class Upload:
    path: Path  # a temporary file in the run's folder: the caller moves or deletes it
    size: int
    sha256: str


async def receive_file(request: Request, folder: Path, what: str) -> Upload:
    """Stream the body to a temporary file in ``folder``, counting and hashing it.

    The body limit is enforced by ``backend.app.BodyLimitMiddleware``.
    """
    await anyio.to_thread.run_sync(lambda: folder.mkdir(parents=True, exist_ok=True))
    tmp = folder / f".upload-{uuid.uuid4().hex}.tmp"
    try:
        size = 0
        digest = hashlib.sha256()
        with tmp.open("wb") as f:
            async for chunk in request.stream():
                size += len(chunk)
                digest.update(chunk)
                f.write(chunk)
        if size == 0:
            raise Invalid.at(["body"], f"empty {what}")
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return Upload(tmp, size, digest.hexdigest())
