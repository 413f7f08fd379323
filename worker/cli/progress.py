"""A terminal progress bar for ``ugarl train``: steps/s, success, ETA."""

from __future__ import annotations

from pathlib import Path

from tqdm import tqdm

from worker.contract.records import Record
from worker.core.reporting import Reporter


class ProgressReporter:
    """Wraps another reporter and draws a tqdm bar over env steps."""

    def __init__(self, inner: Reporter, total_steps: int, done_steps: int = 0) -> None:
        self.inner = inner
        self.total = total_steps
        self.done = done_steps
        self.bar: tqdm | None = None
        self.success: list[float] = []
        self.test_success: float | None = None

    def _start(self) -> tqdm:
        """The bar, drawn at the first episode (not before a resume's checks passed)."""
        if self.bar is None:
            self.bar = tqdm(total=self.total, initial=self.done, unit="step", dynamic_ncols=True)
        return self.bar

    def _postfix(self) -> None:
        if self.bar is None:
            return
        recent = self.success[-20:]
        post = {"success": f"{sum(recent) / max(len(recent), 1):.2f}"}
        if self.test_success is not None:
            post["test"] = f"{self.test_success:.2f}"
        self.bar.set_postfix(post, refresh=False)

    def episode(self, row: Record) -> None:
        self.inner.episode(row)
        self.success.append(row["success"])
        bar = self._start()
        bar.update(row["env_steps"] - bar.n)
        self._postfix()

    def evaluation(self, row: Record) -> None:
        self.inner.evaluation(row)
        self.test_success = row["test_success"]
        self._postfix()

    def grid(self, grid: Record) -> None:
        self.inner.grid(grid)

    def checkpoint(self, path: Path, episode: int) -> None:
        self.inner.checkpoint(path, episode)

    def recording(self, path: Path, episode: int) -> None:
        self.inner.recording(path, episode)

    def should_stop(self) -> bool:
        return self.inner.should_stop()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
