"""Checkpoint files: one folder per run under the data folder, names chosen by the server.

The size and SHA-256 of every upload are recorded with it and checked at every
download: a missing, truncated or altered file fails the run with an error that
names the checkpoint, instead of being handed to a worker.
"""

from __future__ import annotations

import hashlib
import shutil
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sqlalchemy.orm import Session

from backend.db import Database
from backend.errors import Conflict, Gone, NotFound
from backend.models import Run, utcnow
from backend.storage.common import LeaseHolder, get_run, held, touch


def run_dir(data_dir: Path, run_id: int) -> Path:
    """The run's folder (checkpoints and uploads in progress)."""
    return data_dir / f"run-{int(run_id)}"


def remove_run_files(data_dir: Path, run_id: int) -> None:
    shutil.rmtree(run_dir(data_dir, run_id), ignore_errors=True)


def safe_path(data_dir: Path, relative: str) -> Path | None:
    """``data_dir / relative`` if it stays inside ``data_dir`` (else None)."""
    root = data_dir.resolve()
    path = (root / relative).resolve()
    return path if path.is_relative_to(root) and path != root else None


def check_checkpoint_upload(
    session: Session, holder: LeaseHolder, *, episode: int, lock: bool = False
) -> None:
    """Refuse an upload before its body is stored: the caller must hold the run's lease.

    ``lock``: in a write session, lock the run's row first (``common.get_run``).
    """
    run = held(session, holder, lock=lock)
    if run.checkpoint_episode is not None and episode < run.checkpoint_episode:
        raise Conflict(
            f"checkpoint for episode {episode} is older than the stored one "
            f"({run.checkpoint_episode})"
        )


def store_checkpoint(
    session: Session,
    holder: LeaseHolder,
    *,
    data_dir: Path,
    episode: int,
    upload: Path,
    size: int,
    sha256: str,
) -> dict[str, Any]:
    """Move an uploaded file into place under a server-generated name and record it."""
    check_checkpoint_upload(session, holder, episode=episode, lock=True)
    run_id = holder.run_id
    run = get_run(session, run_id)
    relative = f"{run_dir(Path(), run_id).name}/ckpt-{episode:09d}-{uuid.uuid4().hex[:12]}.bin"
    final = data_dir / relative
    final.parent.mkdir(parents=True, exist_ok=True)
    upload.replace(final)
    old = run.checkpoint_path
    run.checkpoint_path = relative
    run.checkpoint_episode = episode
    run.checkpoint_bytes = size
    run.checkpoint_sha256 = sha256
    touch(session, run)
    try:
        session.commit()
    except Exception:
        final.unlink(missing_ok=True)
        raise
    if old and old != relative and (old_path := safe_path(data_dir, old)) is not None:
        old_path.unlink(missing_ok=True)
    return {"episode": episode, "bytes": size, "sha256": sha256}


def describe(run: Run) -> str:
    """How errors name a run's checkpoint."""
    return f"checkpoint at episode {run.checkpoint_episode} ({run.checkpoint_path})"


def sha256_file(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as f:
        while chunk := f.read(1 << 20):
            digest.update(chunk)
    return digest.hexdigest()


def checkpoint_problem(run: Run, data_dir: Path, checksum: bool = True) -> str | None:
    """Why the run's recorded checkpoint cannot be used (None: it is intact or there is none).

    Checks existence and size, then (``checksum``) the SHA-256 recorded at upload.
    """
    if run.checkpoint_path is None or run.checkpoint_episode is None:
        return None
    path = safe_path(data_dir, run.checkpoint_path)
    if path is None or not path.is_file():
        return f"{describe(run)} is missing"
    size = path.stat().st_size
    if run.checkpoint_bytes is not None and size != run.checkpoint_bytes:
        return f"{describe(run)} is {size} bytes, {run.checkpoint_bytes} were uploaded"
    if (
        checksum
        and run.checkpoint_sha256 is not None
        and sha256_file(path) != run.checkpoint_sha256
    ):
        return f"{describe(run)} does not match the checksum (SHA-256) recorded at upload"
    return None


@dataclass(frozen=True)
class CheckpointFile:
    """A held run's intact latest checkpoint: its file and what the download says about it."""

    path: Path
    episode: int
    sha256: str


class UnusableCheckpoint(Exception):
    """The run's recorded checkpoint file is missing or altered (``problem`` says how)."""

    def __init__(self, problem: str) -> None:
        super().__init__(problem)
        self.problem = problem


def checkpoint_file(session: Session, holder: LeaseHolder, *, data_dir: Path) -> CheckpointFile:
    """The held run's latest checkpoint after checking its size and checksum.

    404 if there is none; :class:`UnusableCheckpoint` if its file is missing or altered (the
    caller then fails the run: :func:`fail_for_checkpoint`). A read: no row lock.
    """
    run = held(session, holder.named(None), lock=False)
    if run.checkpoint_path is None or run.checkpoint_episode is None:
        raise NotFound(f"run {holder.run_id} has no checkpoint")
    problem = checkpoint_problem(run, data_dir)
    if problem is not None:
        raise UnusableCheckpoint(problem)
    path = safe_path(data_dir, run.checkpoint_path)
    assert path is not None
    return CheckpointFile(path, run.checkpoint_episode, run.checkpoint_sha256 or "")


def fail_for_checkpoint(session: Session, holder: LeaseHolder, *, problem: str) -> Gone:
    """Fail the held run (committed) because its checkpoint is unusable; the 410 to raise."""
    run = held(session, holder.named(None))
    now = utcnow()
    run.status = "failed"
    run.finished_at = now
    run.lease_expires_at = None
    run.error = f"{problem}; retry the run from scratch"
    run.traceback = None
    touch(session, run, now)
    session.commit()
    return Gone(f"run {holder.run_id}: {run.error}")


def serve_checkpoint(db: Database, holder: LeaseHolder, *, data_dir: Path) -> CheckpointFile:
    """:func:`checkpoint_file` on a read snapshot (hashing a large file must not hold the write
    lock); an unusable file fails the run in a write transaction and raises its 410."""
    try:
        with db.read() as session:
            return checkpoint_file(session, holder, data_dir=data_dir)
    except UnusableCheckpoint as exc:
        with db.write() as session:
            raise fail_for_checkpoint(session, holder, problem=exc.problem) from None
