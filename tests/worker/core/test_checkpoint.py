"""Checkpoints: a safe format (tensors and plain data only) and exact resumes after any stop."""

from __future__ import annotations

import os
import pickle
import shutil
from pathlib import Path
from typing import Any

import pytest
import torch

from worker.contract.config import TrainConfig
from worker.core.checkpoint import CheckpointRefused, load_checkpoint
from worker.core.reporting import NullReporter
from worker.core.train import train

SMALL = {
    "task": "reach_2d",
    "hidden": 64,
    "layers": 2,
    "batch_size": 64,
    "n_candidates": 64,
    "grid_size": 8,
    "eval_every": 2,
    "eval_episodes": 2,
    "updates_per_cycle": 10,
    "steps": 400,
}


class Payload:
    """A pickle that writes ``marker`` when unpickled (what an attacker would upload)."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[Any, ...]:
        return (os.system, (f"touch {self.marker}",))


def _plain(value: Any) -> bool:
    """Only tensors and plain containers of plain values: what weights_only accepts."""
    if isinstance(value, torch.Tensor) or value is None:
        return True
    if type(value) in (bool, int, float, str):
        return True
    if type(value) in (dict,) or type(value).__name__ == "OrderedDict":
        return all(type(k) in (str, int) and _plain(v) for k, v in value.items())
    if type(value) in (list, tuple):
        return all(_plain(v) for v in value)
    return False


@pytest.mark.slow
@pytest.mark.parametrize("critic", ["mc_dropout", "ensemble", "concrete_dropout"])
def test_every_part_of_a_checkpoint_is_tensors_or_plain_data(tmp_path: Path, critic: str) -> None:
    cfg = TrainConfig(critic=critic, checkpoint_every=2, **{**SMALL, "steps": 200})
    train(cfg, tmp_path, NullReporter())
    raw = torch.load(tmp_path / "checkpoint.pt", map_location="cpu", weights_only=True)
    assert _plain(raw)
    state = load_checkpoint(tmp_path / "checkpoint.pt")
    for part in ("agent", "buffer", "collector", "episodes", "env_steps", "epoch"):
        assert part in state
    assert state["episodes"] == 4
    assert state["buffer"]["obs"].shape[0] == 4  # replay contents
    assert len(state["collector"]["pending_evaluations"]) == 0


def test_a_pickle_payload_is_refused_and_never_runs(tmp_path: Path) -> None:
    marker = tmp_path / "pwned"
    evil = tmp_path / "evil.pt"
    torch.save({"agent": Payload(marker)}, evil)  # a zip checkpoint with a pickled object
    raw = tmp_path / "raw.pkl"
    raw.write_bytes(pickle.dumps(Payload(marker), protocol=2))  # a bare pickle
    for path in (evil, raw):
        with pytest.raises(CheckpointRefused, match="refused"):
            load_checkpoint(path)
    cfg = TrainConfig(critic="nn", **{**SMALL, "steps": 100})
    with pytest.raises(CheckpointRefused, match=f"checkpoint {evil} refused"):
        train(cfg, tmp_path / "run", NullReporter(), resume=evil)
    assert not marker.exists()


@pytest.mark.slow
def test_a_truncated_or_foreign_file_is_refused_with_a_clear_error(tmp_path: Path) -> None:
    cfg = TrainConfig(critic="nn", **{**SMALL, "steps": 100})
    train(cfg, tmp_path, NullReporter())
    good = (tmp_path / "checkpoint.pt").read_bytes()
    torn = tmp_path / "torn.pt"
    torn.write_bytes(good[: len(good) // 2])
    with pytest.raises(CheckpointRefused, match="unreadable"):
        load_checkpoint(torn)
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)  # safe, but not a ugarl checkpoint
    with pytest.raises(CheckpointRefused, match="not a ugarl checkpoint"):
        load_checkpoint(foreign)


class StopAt(NullReporter):
    """Records everything; ``should_stop`` turns true once ``stop_after`` records were
    reported (a SIGTERM arriving while a cycle's records are handed over, i.e. while the
    collector already rolls out the next cycle and the learner is about to update)."""

    def __init__(self, stop_after: int | None = None, keep: Path | None = None) -> None:
        self.rows: list[tuple[str, Any]] = []
        self.stop_after = stop_after
        self.keep = keep
        self.checkpoints: list[int] = []

    def episode(self, row: dict[str, Any]) -> None:
        self.rows.append(("episode", {k: v for k, v in row.items() if k != "wall_time"}))

    def evaluation(self, row: dict[str, Any]) -> None:
        self.rows.append(("evaluation", row))

    def grid(self, grid: dict[str, Any]) -> None:
        self.rows.append(("grid", grid))

    def checkpoint(self, path: Path, episode: int) -> None:
        self.checkpoints.append(episode)
        if self.keep is not None:
            shutil.copy(path, self.keep)

    def should_stop(self) -> bool:
        return self.stop_after is not None and len(self.rows) >= self.stop_after


def _episode_rows(rows: list[tuple[str, Any]], start: int) -> list[Any]:
    return [r for kind, r in rows if kind == "episode" and r["episode"] >= start]


@pytest.mark.slow
@pytest.mark.parametrize(("pipeline", "stop_after"), [(True, 3), (True, 13), (False, 5)])
def test_a_graceful_stop_resumes_exactly_like_an_uninterrupted_run(
    tmp_path: Path, pipeline: bool, stop_after: int
) -> None:
    cfg = TrainConfig(
        critic="mc_dropout", checkpoint_every=50, pipeline=pipeline, **{**SMALL, "steps": 700}
    )
    full = StopAt()
    train(cfg, tmp_path / "full", full)
    stopped = StopAt(stop_after, keep=tmp_path / "stop.pt")
    result = train(cfg, tmp_path / "stopped", stopped)
    assert result.stopped and 0 < result.episodes < 14
    e = stopped.checkpoints[-1]
    assert e == result.episodes and e % cfg.episodes_per_cycle == 0  # a cycle boundary
    resumed = StopAt()
    train(cfg, tmp_path / "resumed", resumed, resume=tmp_path / "stop.pt")
    assert _episode_rows(resumed.rows, e) == _episode_rows(full.rows, e)
    evals = [r for kind, r in full.rows if kind == "evaluation"]
    got = [r for kind, r in stopped.rows + resumed.rows if kind == "evaluation"]
    assert {r["epoch"]: r for r in got} == {r["epoch"]: r for r in evals}
    grids = [r["values_b64"] for kind, r in full.rows if kind == "grid" and r["episode"] >= e]
    assert [r["values_b64"] for kind, r in resumed.rows if kind == "grid"] == grids
