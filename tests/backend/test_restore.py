"""``ugarl db restore``: the study's committed snapshot loaded into an empty database (SQLite and
PostgreSQL) reports what the snapshot reports, and a server on it submits only the runs the
snapshot lacks."""

from __future__ import annotations

import csv
import json
import shutil
import subprocess
from pathlib import Path
from typing import Any

import pytest

from backend.db import Database
from backend.restore import RESTORED_TAG, RestoreError, restore_snapshot
from backend.storage.studies import DbSource
from tests.support.server import REPO, LiveServer, ugarl_command
from worker.study.load import load_study
from worker.study.registration import RegistrationCommit
from worker.study.results import compute
from worker.study.source import CsvSource, Record

SNAPSHOT = REPO / "docs" / "reproduction" / "registered" / "data"
NONE = RegistrationCommit("paired-holm-2026-12-20b", None, None, "not in this test")


class AsRestored(CsvSource):
    """The snapshot as a restore brings it back: finished runs whole, unfinished ones queued
    afresh under their ids, failed and cancelled ones left out."""

    def runs(self, tag: str) -> list[Record]:
        out = []
        for r in super().runs(tag):
            if r["status"] == "succeeded":
                out.append(r)
            elif r["status"] in ("queued", "running"):
                out.append(
                    {**r, "status": "queued", "env_steps": 0, "started_at": None,
                     "finished_at": None}
                )  # fmt: skip
        return out

    def _done(self, run_id: int) -> bool:
        return any(r["id"] == run_id and r["status"] == "succeeded" for r in self.all_runs())

    def evaluations(self, run_id: int) -> list[Record]:
        return super().evaluations(run_id) if self._done(run_id) else []

    def wall_time(self, run_id: int) -> float | None:
        return super().wall_time(run_id) if self._done(run_id) else None

    def grid_episodes(self, run_id: int) -> list[int]:
        return super().grid_episodes(run_id) if self._done(run_id) else []

    def grid(self, run_id: int, episode: int) -> Record | None:
        return super().grid(run_id, episode) if self._done(run_id) else None


def _plain(value: Any) -> Any:
    return json.loads(json.dumps(value, default=lambda o: o.tolist()))


def _key(name: str) -> tuple[str, str, str]:
    """(task, critic, seed) of a run name: names spell a config's other fields as submitted."""
    parts = name.split("/")
    return parts[0], parts[1], parts[-1]


def _rows(folder: Path) -> tuple[list[str], list[dict[str, str]]]:
    with (folder / "runs.csv").open(newline="", encoding="utf-8") as f:
        reader = csv.DictReader(f)
        return list(reader.fieldnames or []), list(reader)


def _write_rows(folder: Path, header: list[str], rows: list[dict[str, str]]) -> None:
    with (folder / "runs.csv").open("w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, header, lineterminator="\n")
        w.writeheader()
        w.writerows(rows)


def _copy(tmp_path: Path) -> Path:
    folder = tmp_path / "snapshot"
    shutil.copytree(SNAPSHOT, folder)
    return folder


@pytest.mark.slow
def test_a_restored_snapshot_reports_what_the_snapshot_reports(
    database_url: str, tmp_path: Path
) -> None:
    # The committed snapshot, with one finished run marked failed (a restore leaves it out).
    folder = _copy(tmp_path)
    header, rows = _rows(folder)
    failed = next(r for r in rows if r["status"] == "succeeded")
    failed["status"] = "failed"
    _write_rows(folder, header, rows)

    done = restore_snapshot(folder, database_url)
    assert done.runs == sum(r["status"] == "succeeded" for r in rows) > 0
    assert done.left_out == {"failed": [int(failed["id"])]}
    assert done.requeued == [int(r["id"]) for r in rows if r["status"] in ("queued", "running")]
    study = load_study("paper")
    expected = compute(study, AsRestored(folder), registration=NONE)
    db = Database.open(database_url)
    try:
        with db.read() as session:
            restored = compute(study, DbSource(session), registration=NONE)
            tagged = DbSource(session).runs(RESTORED_TAG)
    finally:
        db.dispose()
    # Every figure, claim, interval and p-value, to the last digit.
    assert _plain(restored) == _plain(expected)
    assert len(tagged) == done.runs + len(done.requeued)

    # A server on it: `ugarl study run` would submit the run left out and nothing else, and a
    # new run's id follows the restored ones.
    server = LiveServer(tmp_path / "lab", database_url=database_url).start()
    try:
        out = subprocess.run(
            [*ugarl_command(), "study", "run", "paper", "--api", server.url + "/api",
             "--seeds", "5:10", "--dry-run"],
            cwd=REPO, env=server.env, capture_output=True, text=True, timeout=120,
        )  # fmt: skip
        assert out.returncode == 0, out.stderr
        planned = [line.split()[2] for line in out.stdout.splitlines() if line.startswith("would")]
        assert [_key(n) for n in planned] == [_key(failed["name"])], out.stdout[-2000:]
        with server.client() as api:
            config = {"task": "reach_2d", "critic": "nn", "steps": 500}
            new = api.post("/runs", json={"config": config}).json()["runs"][0]
            assert new["id"] == max(int(r["id"]) for r in rows) + 1
    finally:
        server.stop()


def _empty(url: str) -> bool:
    db = Database.open(url)
    try:
        with db.read() as session:
            return not DbSource(session).runs(RESTORED_TAG)
    finally:
        db.dispose()


def test_a_restore_refuses_a_used_database_an_old_snapshot_and_a_bad_config(
    database_url: str, tmp_path: Path
) -> None:
    folder = _copy(tmp_path / "old")
    (folder / "episodes.csv").unlink()
    with pytest.raises(RestoreError, match=r"no episodes\.csv \(a snapshot from before"):
        restore_snapshot(folder, database_url)

    folder = _copy(tmp_path / "bad")
    header, rows = _rows(folder)
    bad = [r for r in rows if r["status"] == "succeeded"][-1]
    bad["config"] = json.dumps({**json.loads(bad["config"]), "steps": -5})
    _write_rows(folder, header, rows)
    with pytest.raises(RestoreError, match=rf"run {bad['id']}: config\.steps: "):
        restore_snapshot(folder, database_url)
    bad["config"], bad["tags"] = json.dumps({**json.loads(bad["config"]), "steps": 500}), '[""]'
    _write_rows(folder, header, rows)
    with pytest.raises(RestoreError, match=rf"run {bad['id']}: tags\.0: Value should have at"):
        restore_snapshot(folder, database_url)
    bad["tags"], bad["status"] = "[]", "finished"  # a status the API never stores
    _write_rows(folder, header, rows)
    with pytest.raises(RestoreError, match=rf"run {bad['id']}: status: Input should be"):
        restore_snapshot(folder, database_url)
    assert _empty(database_url)  # one transaction: the runs before it were not kept

    folder = _copy(tmp_path / "twice")
    header, rows = _rows(folder)
    _write_rows(folder, header, [*rows, rows[0]])
    with pytest.raises(RestoreError, match=rf"runs\.csv: run {rows[0]['id']} appears twice"):
        restore_snapshot(folder, database_url)

    folder = _copy(tmp_path / "torn")
    text = (folder / "evaluations.csv").read_text(encoding="utf-8").splitlines()
    text[3] = text[3].replace(",", ",x", 1)  # a torn write: a number that is not one
    (folder / "evaluations.csv").write_text("\n".join(text) + "\n", encoding="utf-8")
    with pytest.raises(RestoreError, match=r"evaluations\.csv line 4: invalid literal"):
        restore_snapshot(folder, database_url)

    folder = _copy(tmp_path / "grid")
    with (folder / "grids.csv").open(newline="", encoding="utf-8") as f:
        reader = csv.DictReader(f)
        header, grids = list(reader.fieldnames or []), list(reader)
    grids[0]["shape"] = "[3, 3]"  # cells that do not fill the shape
    with (folder / "grids.csv").open("w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, header, lineterminator="\n")
        w.writeheader()
        w.writerows(grids)
    with pytest.raises(RestoreError, match=rf"run {grids[0]['run_id']}: grid: "):
        restore_snapshot(folder, database_url)

    restore_snapshot(SNAPSHOT, database_url)
    with pytest.raises(RestoreError, match=r"already holds \d+ rows in runs"):
        restore_snapshot(SNAPSHOT, database_url)


def test_the_cli_restores_and_names_what_it_requeued(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'experiments.db'}"
    command = [*ugarl_command(), "db", "restore", str(SNAPSHOT), "--database-url", url]
    out = subprocess.run(command, cwd=REPO, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    _, rows = _rows(SNAPSHOT)
    finished = sum(r["status"] == "succeeded" for r in rows)
    assert f"ugarl db restore: {finished} finished runs with " in out.stderr
    unfinished = sum(r["status"] in ("queued", "running") for r in rows)
    assert (f"queued {unfinished} unfinished runs again" in out.stderr) == (unfinished > 0)
    again = subprocess.run(command, cwd=REPO, capture_output=True, text=True, timeout=120)
    assert again.returncode == 2 and "restore into an empty database" in again.stderr
