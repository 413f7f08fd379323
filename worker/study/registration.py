"""The commit that registered a study's analysis, and which runs started after it.

A study's ``[registration]`` block carries an ``id`` that first appears in the study file in
the registering commit. :func:`find_registration` asks git for the oldest commit of that file
whose diff adds the id (``git log -S``), so the hash and time cannot be typed in by hand or
changed afterwards. A run is confirmatory only if it started after that commit's time; a
registration not committed yet makes every run post hoc.

Where there is no git history (the image: no ``.git``), the answer comes from the record
``studies/<name>.registration.json`` that ``ugarl study record <name>`` wrote from git;
``tests/worker/study/test_registration.py`` checks every record against git, so a record
typed in by hand or left stale fails CI.
"""

from __future__ import annotations

import functools
import json
import subprocess
from collections.abc import Mapping
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

from worker.study.model import STUDIES_DIR, Study

REPO = STUDIES_DIR.parent


@dataclass(frozen=True)
class RegistrationCommit:
    """The registering commit (None when not found, with the reason in ``error``)."""

    id: str
    commit: str | None
    committed_at: datetime | None
    error: str | None = None
    #: "git" (asked now) or "record" (the checked record, where there is no git history).
    source: str = "git"

    def as_dict(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "commit": self.commit,
            "committed_at": None if self.committed_at is None else self.committed_at.isoformat(),
            "error": self.error,
            "source": self.source,
        }

    def is_after(self, run: Mapping[str, Any]) -> bool:
        """Whether ``run`` started after the registering commit (False when unknown)."""
        started = run.get("started_at")
        if self.committed_at is None or not started:
            return False
        return datetime.fromisoformat(str(started)) > self.committed_at


class NoHistory(Exception):
    """Git cannot answer here: no git, or no repository (an image without ``.git``)."""


@functools.lru_cache(maxsize=32)
def _git_first_commit(marker: str, relpath: str, repo: str) -> tuple[str, str] | str:
    """(hash, committer time) of the oldest commit of ``relpath`` adding ``marker``, or why not."""
    try:
        out = subprocess.run(
            ["git", "-C", repo, "log", "--reverse", "--format=%H %cI", "-S", marker, "--", relpath],
            capture_output=True,
            text=True,
            timeout=30,
            check=False,
        )
    except FileNotFoundError as exc:
        raise NoHistory(f"git is not installed: {exc}") from None
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"git failed: {exc}"
    if out.returncode != 0:
        if "not a git repository" in out.stderr:
            raise NoHistory(out.stderr.strip()[:200])
        return f"git log failed: {out.stderr.strip()[:200]}"
    if is_shallow(repo):  # its oldest commit "adds" every line: git's answer would be wrong
        raise NoHistory(f"{repo} is a shallow clone: its history may not reach the registration")
    lines = [ln for ln in out.stdout.splitlines() if ln.strip()]
    if not lines:
        return f"no commit of {relpath} adds '{marker}' yet (the registration is not committed)"
    commit, when = lines[0].split(" ", 1)
    return commit, when


def is_shallow(repo: str) -> bool:
    """Whether ``repo`` is a shallow clone (``git clone --depth``)."""
    out = subprocess.run(
        ["git", "-C", repo, "rev-parse", "--is-shallow-repository"],
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
    )
    return out.stdout.strip() == "true"


def record_path(study_file: Path) -> Path:
    """Where a study's registration record lives: beside its file."""
    return study_file.with_suffix(".registration.json")


def find_registration(
    study: Study, study_file: Path | None = None, repo: Path = REPO
) -> RegistrationCommit | None:
    """The commit that registered ``study``'s rules; None when the study registers none."""
    reg = study.registration
    if reg is None:
        return None
    path = study_file or STUDIES_DIR / f"{study.name}.toml"
    try:
        relpath = str(path.resolve().relative_to(repo.resolve()))
    except ValueError:
        return _recorded(reg.id, path, f"{path} is not in the repository")
    try:
        found = _git_first_commit(f'id = "{reg.id}"', relpath, str(repo))
    except NoHistory as exc:
        return _recorded(reg.id, path, str(exc))
    if isinstance(found, str):
        return RegistrationCommit(reg.id, None, None, found)
    commit, when = found
    return RegistrationCommit(reg.id, commit, datetime.fromisoformat(when))


def _recorded(reg_id: str, study_file: Path, why: str) -> RegistrationCommit:
    """The record's commit when git cannot answer; else None with both reasons."""
    record = record_path(study_file)
    try:
        data = json.loads(record.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        return RegistrationCommit(reg_id, None, None, f"{why}; no usable record {record}: {exc}")
    if data.get("id") != reg_id:
        return RegistrationCommit(
            reg_id, None, None, f"{why}; {record} records {data.get('id')!r}, not {reg_id!r}"
        )
    return RegistrationCommit(
        reg_id, str(data["commit"]), datetime.fromisoformat(data["committed_at"]), source="record"
    )


def write_record(study: Study, study_file: Path, repo: Path = REPO) -> Path:
    """Write ``study``'s registration record from git (``ugarl study record``)."""
    found = find_registration(study, study_file, repo)
    if found is None or found.commit is None or found.source != "git":
        why = "the study registers nothing" if found is None else found.error
        raise ValueError(f"cannot record {study.name}'s registration: {why}")
    record = record_path(study_file)
    record.write_text(json.dumps(found.as_dict() | {"source": "git"}, indent=2) + "\n")
    return record
