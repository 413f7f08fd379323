"""Checkpoint files: stored under server-made names, older ones refused, paths kept inside."""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest

from backend.db import Database
from backend.errors import Conflict, Forbidden, NotFound
from backend.settings import Settings
from backend.storage import checkpoints, leases, recordings
from backend.storage.common import LeaseHolder

from .conftest import load, queue


def _upload(
    db: Database, settings: Settings, rid: int, lease: str | None, episode: int, data: bytes
) -> dict:
    tmp = settings.data_dir / f"upload-{episode}.tmp"
    tmp.parent.mkdir(parents=True, exist_ok=True)
    tmp.write_bytes(data)
    digest = hashlib.sha256(data).hexdigest()
    with db.write() as s:
        return checkpoints.store_checkpoint(
            s,
            LeaseHolder(rid, lease, "w:1"),
            data_dir=settings.data_dir,
            episode=episode,
            upload=tmp,
            size=len(data),
            sha256=digest,
        )


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def test_store_replace_and_read_back(db: Database, settings: Settings) -> None:
    (rid,) = queue(db)
    with db.write() as s:
        _, lease = leases.claim(s, "w:1", settings)  # type: ignore[misc]
    with db.read() as s, pytest.raises(NotFound, match="has no checkpoint"):
        checkpoints.checkpoint_file(s, LeaseHolder(rid, lease), data_dir=settings.data_dir)
    first_out = {"episode": 2, "bytes": 5, "sha256": _sha(b"first")}
    assert _upload(db, settings, rid, lease, 2, b"first") == first_out
    with db.read() as s:
        first = checkpoints.checkpoint_file(
            s, LeaseHolder(rid, lease), data_dir=settings.data_dir
        ).path
    second_out = {"episode": 4, "bytes": 7, "sha256": _sha(b"second!")}
    assert _upload(db, settings, rid, lease, 4, b"second!") == second_out
    with db.read() as s:
        found = checkpoints.checkpoint_file(s, LeaseHolder(rid, lease), data_dir=settings.data_dir)
        path, episode = found.path, found.episode
    assert (path.read_bytes(), episode) == (b"second!", 4)
    assert not first.exists()  # the replaced file is gone
    assert path.parent == checkpoints.run_dir(settings.data_dir, rid).resolve()
    assert load(db, rid).checkpoint_episode == 4
    with pytest.raises(Conflict, match="older than the stored one"):
        _upload(db, settings, rid, lease, 3, b"old")


def test_only_a_running_run_takes_a_checkpoint(db: Database, settings: Settings) -> None:
    (rid,) = queue(db)
    with pytest.raises(Forbidden, match="must carry its lease"):
        _upload(db, settings, rid, None, 1, b"x")
    with pytest.raises(Conflict, match="not the run's current one"):
        _upload(db, settings, rid, "a-guessed-lease", 1, b"x")


def test_safe_path_stays_inside_the_data_folder(tmp_path: Path) -> None:
    assert (
        checkpoints.safe_path(tmp_path, "run-1/ckpt.bin") == tmp_path.resolve() / "run-1/ckpt.bin"
    )
    assert checkpoints.safe_path(tmp_path, "../escape.bin") is None
    assert checkpoints.safe_path(tmp_path, "/etc/passwd") is None
    assert checkpoints.safe_path(tmp_path, ".") is None


def test_the_resumed_recording_is_read_on_a_read_only_snapshot(
    db: Database, settings: Settings
) -> None:
    """The recording a resumed run continues is looked up in a read session (the download
    route's), on PostgreSQL's READ ONLY transaction too."""
    (rid,) = queue(db)
    with db.write() as s:
        _, lease = leases.claim(s, "w:1", settings)  # type: ignore[misc]
    _upload(db, settings, rid, lease, 4, b"state")
    tmp = checkpoints.run_dir(settings.data_dir, rid) / "upload.tmp"
    tmp.write_bytes(b"rrd")
    holder = LeaseHolder(rid, lease, "w:1")
    with db.write() as s:
        recordings.store_recording(s, holder, data_dir=settings.data_dir, episode=4, upload=tmp)
    with db.read() as s:
        path, episode = recordings.resume_recording(s, holder, data_dir=settings.data_dir)
    assert (path.read_bytes(), episode) == (b"rrd", 4)
