"""Checkpoint files: one folder per run under the data folder, names chosen by the server."""

from __future__ import annotations

import shutil
import uuid
from pathlib import Path
from typing import Any

from sqlalchemy.orm import Session

from backend.errors import Conflict, NotFound
from backend.storage.common import get_run, touch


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
    session: Session, run_id: int, worker: str | None, episode: int
) -> None:
    """Refuse an upload before its body is stored: the run must be running (held)."""
    run = get_run(session, run_id)
    if run.status != "running" or (worker is not None and run.worker != worker):
        raise Conflict(f"run {run_id} is not running for worker {worker!r}")
    if run.checkpoint_episode is not None and episode < run.checkpoint_episode:
        raise Conflict(
            f"checkpoint for episode {episode} is older than the stored one "
            f"({run.checkpoint_episode})"
        )


def store_checkpoint(
    session: Session, data_dir: Path, run_id: int, worker: str | None, episode: int, upload: Path
) -> dict[str, Any]:
    """Move an uploaded file into place under a server-generated name and record it."""
    check_checkpoint_upload(session, run_id, worker, episode)
    run = get_run(session, run_id)
    relative = f"{run_dir(Path(), run_id).name}/ckpt-{episode:09d}-{uuid.uuid4().hex[:12]}.bin"
    final = data_dir / relative
    final.parent.mkdir(parents=True, exist_ok=True)
    upload.replace(final)
    old = run.checkpoint_path
    run.checkpoint_path = relative
    run.checkpoint_episode = episode
    touch(session, run)
    try:
        session.commit()
    except Exception:
        final.unlink(missing_ok=True)
        raise
    if old and old != relative and (old_path := safe_path(data_dir, old)) is not None:
        old_path.unlink(missing_ok=True)
    return {"episode": episode, "bytes": final.stat().st_size}


def checkpoint_file(session: Session, data_dir: Path, run_id: int) -> tuple[Path, int]:
    """The latest checkpoint's path and episode; 404 if there is none or its file is gone."""
    run = get_run(session, run_id)
    if run.checkpoint_path is None or run.checkpoint_episode is None:
        raise NotFound(f"run {run_id} has no checkpoint")
    path = safe_path(data_dir, run.checkpoint_path)
    if path is None or not path.is_file():
        raise NotFound(f"run {run_id}: checkpoint file is missing")
    return path, run.checkpoint_episode
