"""Request bodies streamed to a file in a run's folder (checkpoints, recordings)."""

from __future__ import annotations

import hashlib
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import anyio
from fastapi import Request
from sqlalchemy.orm import Session

from backend.db import Database
from backend.errors import Invalid
from backend.storage import checkpoints
from backend.storage.common import LeaseHolder


@dataclass
class Upload:
    path: Path  # a temporary file in the run's folder: the caller moves or deletes it
    size: int
    sha256: str


async def receive_file(request: Request, folder: Path, what: str) -> Upload:
    """Stream the body to a temporary file in ``folder``, counting and hashing it.

    The body limit is enforced by ``backend.security.BodyGuard``.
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


async def store_held_upload(
    request: Request,
    db: Database,
    holder: LeaseHolder,
    *,
    data_dir: Path,
    episode: int,
    what: str,
    store: Callable[[Session, Upload], dict[str, Any]],
) -> dict[str, Any]:
    """A lease holder's file upload: refused before the body is read if the caller does not
    hold the run, streamed to the run's folder, then ``store``d under the write lock."""

    def check() -> None:
        with db.read() as s:  # checked again under the write lock when storing
            checkpoints.check_checkpoint_upload(s, holder, episode=episode)

    await anyio.to_thread.run_sync(check)
    upload = await receive_file(request, checkpoints.run_dir(data_dir, holder.run_id), what)

    def write() -> dict[str, Any]:
        with db.write() as s:
            return store(s, upload)

    try:
        return await anyio.to_thread.run_sync(write)
    finally:
        upload.path.unlink(missing_ok=True)
