"""The seam between the training loop and whoever watches it.

``worker.core.train.train`` calls a :class:`Reporter` after every training episode,
evaluation epoch, uncertainty grid and checkpoint. The terminal CLI writes
JSON lines into a run folder (:class:`RunFolderReporter`); the HTTP client
(``worker.client.reporter``) streams the same records to the API. The records are plain
JSON-able dicts so both sides agree on one schema without sharing classes.

The record schemas (keys every producer writes) are ``worker.contract.records``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Protocol

from worker.contract.records import Record


class Reporter(Protocol):
    """What the training loop tells the outside world."""

    def episode(self, row: Record) -> None: ...

    def evaluation(self, row: Record) -> None: ...

    def grid(self, grid: Record) -> None: ...

    def checkpoint(self, path: Path, episode: int) -> None:
        """A resumable checkpoint covering episodes ``< episode`` was written to ``path``."""

    def recording(self, path: Path, episode: int) -> None:
        """The Rerun recording of episodes ``< episode`` is at ``path`` (before that checkpoint)."""

    def should_stop(self) -> bool:
        """Polled once per episode; True stops training cleanly (cancellation)."""


class NullReporter:
    """Discards everything (benchmarks, tests)."""

    def episode(self, row: Record) -> None:
        pass

    def evaluation(self, row: Record) -> None:
        pass

    def grid(self, grid: Record) -> None:
        pass

    def checkpoint(self, path: Path, episode: int) -> None:
        pass

    def recording(self, path: Path, episode: int) -> None:
        pass

    def should_stop(self) -> bool:
        return False


class RunFolderReporter:
    """Writes a run folder: ``episodes.jsonl``, ``evaluations.jsonl``, ``grids.jsonl``.

    Lines are flushed as they are written so a crash loses at most the line
    being written; on resume, rows the resumed checkpoint had not reported yet
    are dropped first so every index appears once: episodes and grids from
    ``resume_episode`` on, evaluations from epoch ``resume_epoch`` on (the
    checkpoint's count of reported evaluations: an epoch still pending in the
    checkpoint, see ``worker.core.collector``, is reported again by the resumed run).
    """

    def __init__(
        self, out: Path, resume_episode: int | None = None, resume_epoch: int | None = None
    ) -> None:
        self.out = out
        out.mkdir(parents=True, exist_ok=True)
        names = ("episodes", "evaluations", "grids")
        if (resume_episode is None) != (resume_epoch is None):
            raise ValueError("resume_episode and resume_epoch come together (the checkpoint's)")
        if resume_episode is not None and resume_epoch is not None:
            _truncate_jsonl(out / "episodes.jsonl", "episode", resume_episode)
            _truncate_jsonl(out / "grids.jsonl", "episode", resume_episode)
            _truncate_jsonl(out / "evaluations.jsonl", "epoch", resume_epoch)
        self._files = {n: (out / f"{n}.jsonl").open("a", encoding="utf-8") for n in names}
        self.last_checkpoint: Path | None = None

    def _write(self, name: str, row: Record) -> None:
        f = self._files[name]
        f.write(json.dumps(row, allow_nan=False) + "\n")
        f.flush()

    def episode(self, row: Record) -> None:
        self._write("episodes", row)

    def evaluation(self, row: Record) -> None:
        self._write("evaluations", row)

    def grid(self, grid: Record) -> None:
        self._write("grids", grid)

    def checkpoint(self, path: Path, episode: int) -> None:
        self.last_checkpoint = path

    def recording(self, path: Path, episode: int) -> None:
        pass  # already in the folder

    def should_stop(self) -> bool:
        return False

    def close(self) -> None:
        for f in self._files.values():
            f.close()


def _truncate_jsonl(path: Path, key: str, first_dropped: int) -> None:
    """Keep only the rows whose ``key`` is below ``first_dropped``."""
    if not path.exists():
        return
    kept = []
    for line in path.read_text(encoding="utf-8").splitlines():
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            break  # a torn last line from a crash
        if row.get(key, 0) < first_dropped:
            kept.append(line)
    path.write_text("".join(k + "\n" for k in kept), encoding="utf-8")
