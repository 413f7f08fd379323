"""Where a study's results are read from, and their CSV snapshot.

:class:`Source` is what ``worker.study.results`` needs: the run records, each run's evaluation
rows and training time, and a grid by episode. ``worker.client.studies.ApiSource`` reads them
over HTTP (CLI, report); the service implements the same protocol on its database session
(``backend/storage/studies.py``), so the page and the report compute the same numbers.
:class:`RecordingSource` keeps what a report read and saves it as CSV; :class:`CsvSource`
reads such a snapshot back, so the report can be rebuilt without the API, and
``backend/restore.py`` loads one into an empty database, so a study goes on from its committed
snapshot on a machine that lost the database.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from worker.contract.records import EVALUATION_KEYS, GRID_KEYS, Record


class Source(Protocol):
    def runs(self, tag: str) -> list[Record]:
        """Every run record (``GET /api/runs`` items) carrying ``tag``."""

    def evaluations(self, run_id: int) -> list[Record]: ...

    def wall_time(self, run_id: int) -> float | None:
        """The run's training time: its last episode's ``wall_time``."""

    def last_episode(self, run_id: int) -> Record | None:
        """The run's last episode record (every key the worker sent), or None."""

    def grid_episodes(self, run_id: int) -> list[int]: ...

    def grid(self, run_id: int, episode: int) -> Record | None:
        """The grid record with ``values`` as a float array [rows, cols], or None."""


def wall_time_of(last_episode: Record | None) -> float | None:
    """A run's training time from its last episode record (:meth:`Source.wall_time`)."""
    value = None if last_episode is None else last_episode.get("wall_time")
    return None if value is None else float(value)


# --------------------------------------------------------------------------- CSV snapshots

RUN_COLUMNS = (
    "id",
    "status",
    "name",
    "tags",
    "config",
    "started_at",
    "finished_at",
    "env_steps",
    "total_steps",
    "wall_time",
    "code_version",
    "continued_from",
)
#: The evaluation record's keys (``worker.contract.records``) with the run they belong to.
EVAL_COLUMNS = ("run_id", *EVALUATION_KEYS)
#: A run's last episode record, as JSON (a snapshot keeps it so that a restore has the run's
#: training time and episode count).
EPISODE_COLUMNS = ("run_id", "record")
#: The grid record's keys with the run, the cells decoded into ``values`` (written last).
GRID_COLUMNS = ("run_id", *(k for k in GRID_KEYS if k != "values_b64"), "values")


class RecordingSource:
    """Passes reads through to ``inner`` and keeps what was read, to save it as CSV."""

    def __init__(self, inner: Source) -> None:
        self.inner = inner
        self.run_records: list[Record] = []
        self.evals: dict[int, list[Record]] = {}
        self.walls: dict[int, float | None] = {}
        self.last_episodes: dict[int, Record | None] = {}
        self.grid_lists: dict[int, list[int]] = {}
        self.grids: dict[tuple[int, int], Record | None] = {}

    def runs(self, tag: str) -> list[Record]:
        self.run_records = self.inner.runs(tag)
        return self.run_records

    def evaluations(self, run_id: int) -> list[Record]:
        if run_id not in self.evals:
            self.evals[run_id] = self.inner.evaluations(run_id)
        return self.evals[run_id]

    def wall_time(self, run_id: int) -> float | None:
        if run_id not in self.walls:
            self.walls[run_id] = self.inner.wall_time(run_id)
        return self.walls[run_id]

    def last_episode(self, run_id: int) -> Record | None:
        if run_id not in self.last_episodes:
            self.last_episodes[run_id] = self.inner.last_episode(run_id)
        return self.last_episodes[run_id]

    def grid_episodes(self, run_id: int) -> list[int]:
        if run_id not in self.grid_lists:
            self.grid_lists[run_id] = self.inner.grid_episodes(run_id)
        return self.grid_lists[run_id]

    def grid(self, run_id: int, episode: int) -> Record | None:
        if (run_id, episode) not in self.grids:
            self.grids[(run_id, episode)] = self.inner.grid(run_id, episode)
        return self.grids[(run_id, episode)]

    def save(self, folder: Path) -> list[Path]:
        """``runs.csv``, ``evaluations.csv``, ``grids.csv`` (every number the report read),
        ``grid_lists.csv`` and ``episodes.csv`` (each run's last episode).

        Every run's evaluations, training time and last episode are saved (not only those
        read), so the snapshot holds every stored curve of the study.
        """
        folder.mkdir(parents=True, exist_ok=True)
        for run in self.run_records:
            if run["status"] == "succeeded" or run["status"] == "running":
                self.evaluations(run["id"])
                self.wall_time(run["id"])
                self.last_episode(run["id"])
        paths = [folder / "runs.csv", folder / "evaluations.csv", folder / "grids.csv"]
        with paths[0].open("w", newline="", encoding="utf-8") as f:
            w = csv.writer(f, lineterminator="\n")
            w.writerow(RUN_COLUMNS)
            for r in sorted(self.run_records, key=lambda r: r["id"]):
                row = {**r, "wall_time": self.walls.get(r["id"])}
                w.writerow(_cell(row.get(k)) for k in RUN_COLUMNS)
        with paths[1].open("w", newline="", encoding="utf-8") as f:
            w = csv.writer(f, lineterminator="\n")
            w.writerow(EVAL_COLUMNS)
            for rid in sorted(self.evals):
                for e in self.evals[rid]:
                    w.writerow(_cell({**e, "run_id": rid}.get(k)) for k in EVAL_COLUMNS)
        with paths[2].open("w", newline="", encoding="utf-8") as f:
            w = csv.writer(f, lineterminator="\n")
            w.writerow(GRID_COLUMNS)
            for (rid, _), g in sorted(self.grids.items()):
                if g is None:
                    continue
                # 9 significant digits round-trip float32 exactly.
                values = np.asarray(g["values"], dtype=np.float32)
                text = (
                    "["
                    + ",".join(
                        "[" + ",".join(f"{v:.9g}" if math.isfinite(v) else "NaN" for v in r) + "]"
                        for r in values.tolist()
                    )
                    + "]"
                )
                row = {**g, "run_id": rid}
                w.writerow([*(_cell(row.get(k)) for k in GRID_COLUMNS[:-1]), text])
        listing = folder / "grid_lists.csv"
        with listing.open("w", newline="", encoding="utf-8") as f:
            w = csv.writer(f, lineterminator="\n")
            w.writerow(("run_id", "episodes"))
            for rid, eps in sorted(self.grid_lists.items()):
                w.writerow((rid, json.dumps(eps)))
        episodes = folder / "episodes.csv"
        with episodes.open("w", newline="", encoding="utf-8") as f:
            w = csv.writer(f, lineterminator="\n")
            w.writerow(EPISODE_COLUMNS)
            for rid, ep in sorted(self.last_episodes.items()):
                if ep is not None:
                    w.writerow((rid, json.dumps(ep, separators=(",", ":"))))
        return [*paths, listing, episodes]


def _cell(v: Any) -> Any:
    if v is None:
        return ""
    return json.dumps(v) if isinstance(v, list | dict) else v


def _num(v: str) -> float | None:
    return None if v == "" else float(v)


class SnapshotError(ValueError):
    """A snapshot file that is missing or does not parse; the message names the file and line."""


def _each(path: Path, parse: Callable[[dict[str, str]], None]) -> None:
    """``parse`` every row of the CSV file ``path``; a bad row raises :class:`SnapshotError`."""
    try:
        f = path.open(newline="", encoding="utf-8")
    except OSError as exc:
        raise SnapshotError(f"{path}: {exc.strerror}") from None
    with f:
        reader = csv.DictReader(f)
        try:
            for row in reader:
                parse(row)
        except KeyError as exc:
            raise SnapshotError(f"{path}: no column {exc}") from None
        except (ValueError, TypeError, csv.Error) as exc:
            raise SnapshotError(f"{path} line {reader.line_num}: {exc}") from None


class CsvSource:
    """A :class:`RecordingSource` snapshot read back: the report rebuilt without the API."""

    def __init__(self, folder: Path) -> None:
        self._runs: list[Record] = []
        self._walls: dict[int, float | None] = {}
        self._evals: dict[int, list[Record]] = {}
        self._grids: dict[tuple[int, int], Record] = {}
        self._lists: dict[int, list[int]] = {}
        #: None for a snapshot from before ``episodes.csv`` (the report does not need it).
        self.last_episodes: dict[int, Record] | None = None

        def run(r: dict[str, str]) -> None:
            rid = int(r["id"])
            self._walls[rid] = _num(r["wall_time"])
            self._runs.append(
                {
                    "id": rid,
                    "status": r["status"],
                    "name": r["name"],
                    "tags": json.loads(r["tags"] or "[]"),
                    "config": json.loads(r["config"]),
                    "started_at": r["started_at"] or None,
                    "finished_at": r["finished_at"] or None,
                    "env_steps": int(float(r["env_steps"] or 0)),
                    "total_steps": int(float(r["total_steps"] or 0)),
                    # Snapshots before these columns have none.
                    "code_version": r.get("code_version") or None,
                    "continued_from": int(r["continued_from"]) if r.get("continued_from") else None,
                }
            )

        def evaluation(e: dict[str, str]) -> None:
            rec = {
                "epoch": int(e["epoch"]),
                "episode": int(e["episode"]),
                "env_steps": int(e["env_steps"]),
                "test_success": _num(e["test_success"]),
                "safe_success": _num(e["safe_success"]),
                "test_return": _num(e["test_return"]),
            }
            self._evals.setdefault(int(e["run_id"]), []).append(rec)

        def grid(g: dict[str, str]) -> None:
            rec: Record = {k: json.loads(g[k]) if g[k] else None for k in GRID_COLUMNS[2:]}
            episode = rec["episode"] = int(g["episode"])
            rec["values"] = np.asarray(rec["values"], dtype=np.float32).astype(np.float64)
            self._grids[(int(g["run_id"]), episode)] = rec

        def grid_list(r: dict[str, str]) -> None:
            self._lists[int(r["run_id"])] = json.loads(r["episodes"])

        last: dict[int, Record] = {}

        def episode(r: dict[str, str]) -> None:
            last[int(r["run_id"])] = json.loads(r["record"])

        _each(folder / "runs.csv", run)
        _each(folder / "evaluations.csv", evaluation)
        _each(folder / "grids.csv", grid)
        _each(folder / "grid_lists.csv", grid_list)
        if (folder / "episodes.csv").exists():
            _each(folder / "episodes.csv", episode)
            self.last_episodes = last

    def runs(self, tag: str) -> list[Record]:
        return [r for r in self._runs if tag in r["tags"]]

    def all_runs(self) -> list[Record]:
        """Every run record of the snapshot, whatever its tags."""
        return list(self._runs)

    def evaluations(self, run_id: int) -> list[Record]:
        return self._evals.get(run_id, [])

    def wall_time(self, run_id: int) -> float | None:
        return self._walls.get(run_id)

    def last_episode(self, run_id: int) -> Record | None:
        return None if self.last_episodes is None else self.last_episodes.get(run_id)

    def grid_episodes(self, run_id: int) -> list[int]:
        return self._lists.get(run_id, [])

    def grid(self, run_id: int, episode: int) -> Record | None:
        return self._grids.get((run_id, episode))

    def held_grids(self, run_id: int) -> list[Record]:
        """The run's grids whose cells the snapshot holds (those its report read), in order."""
        return [g for (rid, _), g in sorted(self._grids.items()) if rid == run_id]
