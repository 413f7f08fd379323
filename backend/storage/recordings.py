"""Rerun recordings: the versions a run's workers uploaded, named by the episode they cover.

A worker uploads the recording of episodes ``< E`` just before the checkpoint at
``E``. The run's folder keeps the newest version (what users open) and the one
that matches the stored checkpoint (what a resumed run continues), so a worker
that dies between the two uploads never leaves a recording ahead of its checkpoint.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from sqlalchemy.orm import Session

from backend.errors import NotFound
from backend.storage.checkpoints import check_checkpoint_upload, run_dir
from backend.storage.common import LeaseHolder, get_run, held

_NAME = re.compile(r"^recording-(\d{9})\.rrd$")


def recording_name(episode: int) -> str:
    return f"recording-{episode:09d}.rrd"


def recordings(data_dir: Path, run_id: int) -> dict[int, Path]:
    """Every stored version of the run's recording, by the episode it covers up to."""
    folder = run_dir(data_dir, run_id)
    if not folder.is_dir():
        return {}
    found = {}
    for path in folder.iterdir():
        if (m := _NAME.match(path.name)) is not None:
            found[int(m.group(1))] = path
    return found


def store_recording(
    session: Session, holder: LeaseHolder, *, data_dir: Path, episode: int, upload: Path
) -> dict[str, Any]:
    """Move an upload into place (lease holder only) and drop versions nobody needs."""
    check_checkpoint_upload(session, holder, episode=episode)
    run_id = holder.run_id
    keep = {episode, get_run(session, run_id).checkpoint_episode}
    final = run_dir(data_dir, run_id) / recording_name(episode)
    upload.replace(final)
    for ep, path in recordings(data_dir, run_id).items():
        if ep not in keep:
            path.unlink(missing_ok=True)
    return {"episode": episode, "bytes": final.stat().st_size}


def latest_recording(data_dir: Path, run_id: int) -> tuple[Path, int]:
    """The version with the most episodes; 404 if the run has none."""
    found = recordings(data_dir, run_id)
    if not found:
        raise NotFound(f"run {run_id} has no recording (yet, or its config has record=off)")
    episode = max(found)
    return found[episode], episode


def resume_recording(session: Session, holder: LeaseHolder, *, data_dir: Path) -> tuple[Path, int]:
    """The version that matches the run's checkpoint (lease holder only); 404 if none.

    A read: no row lock (PostgreSQL refuses one in the read session's READ ONLY transaction).
    """
    run_id = holder.run_id
    episode = held(session, holder.named(None), lock=False).checkpoint_episode
    path = recordings(data_dir, run_id).get(episode) if episode is not None else None
    if path is None or episode is None:
        raise NotFound(f"run {run_id} has no recording for its checkpoint")
    return path, episode
