"""The registering commit: found by git, and in an image without git from a checked record."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest

from worker.study.load import list_studies, load_study
from worker.study.model import STUDIES_DIR
from worker.study.registration import (
    REPO,
    find_registration,
    is_shallow,
    record_path,
    write_record,
)


def _registered() -> list[str]:
    return [p.stem for p in list_studies() if load_study(p.stem).registration is not None]


def test_the_paper_study_is_registered() -> None:
    assert "paper" in _registered()


@pytest.mark.parametrize("name", _registered())
def test_every_record_agrees_with_git(name: str) -> None:
    """A record typed in by hand, or left behind by a new registration, fails here (CI has the
    history: a clean clone)."""
    study = load_study(name)
    path = STUDIES_DIR / f"{name}.toml"
    record = json.loads(record_path(path).read_text())
    assert record["id"] == study.registration.id  # type: ignore[union-attr]
    if is_shallow(str(REPO)):
        return  # a shallow clone's history cannot confirm the commit; a full clone checks it
    from_git = find_registration(study, path)
    assert from_git is not None and from_git.source == "git" and from_git.commit, from_git
    assert (record["id"], record["commit"], record["committed_at"]) == (
        from_git.id,
        from_git.commit,
        from_git.committed_at.isoformat() if from_git.committed_at else None,
    ), f"stale {record_path(path)}: run `ugarl study record {name}`"


def test_without_git_history_the_record_answers(tmp_path: Path) -> None:
    """The image's layout: the studies folder and its records, no ``.git``."""
    shutil.copytree(STUDIES_DIR, tmp_path / "studies")
    study = load_study("paper")
    path = tmp_path / "studies" / "paper.toml"
    found = find_registration(study, path, repo=tmp_path)
    in_git = find_registration(study)
    assert found is not None and in_git is not None
    assert found.source == "record" and found.error is None
    assert (found.commit, found.committed_at) == (in_git.commit, in_git.committed_at)
    # A record of another registration id is refused, not trusted.
    record_path(path).write_text(json.dumps({"id": "other", "commit": "x", "committed_at": "y"}))
    refused = find_registration(study, path, repo=tmp_path)
    assert refused is not None and refused.commit is None and "other" in (refused.error or "")


def test_a_record_is_written_from_git_only(tmp_path: Path) -> None:
    shutil.copytree(STUDIES_DIR, tmp_path / "studies")
    subprocess.run(["git", "init", "-q", str(tmp_path)], check=True)
    study = load_study("paper")
    with pytest.raises(ValueError, match="cannot record paper"):
        write_record(study, tmp_path / "studies" / "paper.toml", repo=tmp_path)
