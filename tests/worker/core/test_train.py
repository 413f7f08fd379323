"""The training loop end to end on the real MuJoCo tasks (small budgets)."""

import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from worker.contract.config import TrainConfig
from worker.contract.grids import decode_grid_values
from worker.contract.records import EPISODE_KEYS, EVALUATION_KEYS, GRID_KEYS
from worker.core import collector
from worker.core.checkpoint import load_checkpoint
from worker.core.reporting import NullReporter, RunFolderReporter
from worker.core.train import Trainer, TrainingDiverged, train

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


class Recorder(NullReporter):
    def __init__(self, keep_checkpoint_at: int | None = None, dest: Path | None = None) -> None:
        self.episodes: list[dict[str, Any]] = []
        self.evaluations: list[dict[str, Any]] = []
        self.grids: list[dict[str, Any]] = []
        self.checkpoints: list[int] = []
        self.evaluations_at: dict[int, int] = {}  # checkpoint episode -> evaluations reported
        self.keep_at, self.dest = keep_checkpoint_at, dest

    def episode(self, row: dict[str, Any]) -> None:
        self.episodes.append(row)

    def evaluation(self, row: dict[str, Any]) -> None:
        self.evaluations.append(row)

    def grid(self, grid: dict[str, Any]) -> None:
        self.grids.append(grid)

    def checkpoint(self, path: Path, episode: int) -> None:
        self.checkpoints.append(episode)
        self.evaluations_at[episode] = len(self.evaluations)
        if episode == self.keep_at and self.dest is not None:
            shutil.copy(path, self.dest)


def strip_time(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{k: v for k, v in r.items() if k != "wall_time"} for r in rows]


@pytest.mark.slow
def test_records_cover_every_episode_with_the_documented_fields(tmp_path: Path) -> None:
    cfg = TrainConfig(critic="mc_dropout", dropout=0.2, **SMALL)
    rec = Recorder()
    result = train(cfg, tmp_path, rec)
    assert result.env_steps == 400 and result.episodes == 8
    assert [r["episode"] for r in rec.episodes] == list(range(8))
    assert [r["env_steps"] for r in rec.episodes] == [50 * (i + 1) for i in range(8)]
    # Exactly the keys of the contract (worker.contract.records), no more, no fewer.
    assert all(set(r) == set(EPISODE_KEYS) for r in rec.episodes), sorted(rec.episodes[0])
    assert all(set(e) == set(EVALUATION_KEYS) for e in rec.evaluations), sorted(rec.evaluations[0])
    assert all(set(g) == set(GRID_KEYS) for g in rec.grids), sorted(rec.grids[0])
    first, last = rec.episodes[0], rec.episodes[-1]
    assert first["critic_loss"] is None  # nothing learned before the first cycle
    for key in ("critic_loss", "actor_loss", "q_mean", "sigma_mean"):
        assert np.isfinite(last[key])
    assert last["score_max"] >= last["score_chosen"] >= last["score_min"] >= 0
    assert last["score_chosen"] == last["score_max"]  # argmax (paper IV-A)
    # reach_2d: goals and the initial gripper lie on one plane.
    assert all(abs(r["goal"][2] - r["initial_pos"][2]) < 1e-4 for r in rec.episodes)
    assert [e["epoch"] for e in rec.evaluations] == [0, 1, 2, 3]
    assert all(0.0 <= e["test_success"] <= 1.0 for e in rec.evaluations)
    # 2-D task: a grid at every episode, finite, non-negative, with its markers.
    assert [g["episode"] for g in rec.grids] == list(range(8))
    for g in rec.grids:
        v = decode_grid_values(g["values_b64"], tuple(g["shape"]))
        assert v.shape == (8, 8) and np.all(np.isfinite(v)) and np.all(v >= 0)
        assert g["goal"] == rec.episodes[g["episode"]]["goal"][:2]
    assert np.ptp(decode_grid_values(rec.grids[-1]["values_b64"], (8, 8))) > 0
    assert (tmp_path / "checkpoint.pt").exists()
    assert json.loads((tmp_path / "config.json").read_text()) == cfg.model_dump(mode="json")


@pytest.mark.slow
@pytest.mark.parametrize("critic", ["mc_dropout", "ensemble", "concrete_dropout"])
def test_same_seed_same_metrics(tmp_path: Path, critic: str) -> None:
    cfg = TrainConfig(critic=critic, **{**SMALL, "steps": 300})
    a, b = Recorder(), Recorder()
    train(cfg, tmp_path / "a", a)
    train(cfg, tmp_path / "b", b)
    assert strip_time(a.episodes) == strip_time(b.episodes)
    assert a.evaluations == b.evaluations
    assert [g["values_b64"] for g in a.grids] == [g["values_b64"] for g in b.grids]
    other = Recorder()
    train(cfg.model_copy(update={"seed": 1}), tmp_path / "c", other)
    assert strip_time(other.episodes) != strip_time(a.episodes)


@pytest.mark.slow
def test_pipelined_and_sequential_loops_are_both_deterministic(tmp_path: Path) -> None:
    cfg = TrainConfig(critic="nn", pipeline=False, **{**SMALL, "steps": 200})
    a, b = Recorder(), Recorder()
    train(cfg, tmp_path / "a", a)
    train(cfg, tmp_path / "b", b)
    assert strip_time(a.episodes) == strip_time(b.episodes)


@pytest.mark.slow
def test_resume_equals_uninterrupted_training(tmp_path: Path) -> None:
    cfg = TrainConfig(critic="mc_dropout", checkpoint_every=4, **{**SMALL, "steps": 500})
    full = Recorder(keep_checkpoint_at=4, dest=tmp_path / "at4.pt")
    train(cfg, tmp_path / "full", full)
    assert full.checkpoints[:2] == [4, 8]
    resumed = Recorder()
    result = train(cfg, tmp_path / "resumed", resumed, resume=tmp_path / "at4.pt")
    assert result.episodes == 10
    assert [r["episode"] for r in resumed.episodes] == list(range(4, 10))
    assert strip_time(resumed.episodes) == strip_time(full.episodes[4:])
    assert resumed.evaluations == [e for e in full.evaluations if e["episode"] > 4]
    assert [g["values_b64"] for g in resumed.grids] == [g["values_b64"] for g in full.grids[4:]]


SPREAD = {**SMALL, "eval_every": 4, "eval_episodes": 3, "steps": 600}  # 2 + 1 per epoch


@pytest.mark.slow
def test_spread_evaluations_equal_evaluating_at_once(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """An epoch's episodes spread over later cycles measure the same policy, same goals."""
    cfg = TrainConfig(critic="nn", **SPREAD)
    spread = Recorder()
    train(cfg, tmp_path / "spread", spread)
    monkeypatch.setattr(collector, "eval_episodes_per_cycle", lambda cfg: 10**6)
    at_once = Recorder()
    train(cfg, tmp_path / "at_once", at_once)
    assert [e["epoch"] for e in spread.evaluations] == [0, 1, 2]
    assert spread.evaluations == at_once.evaluations
    assert strip_time(spread.episodes) == strip_time(at_once.episodes)


@pytest.mark.slow
def test_resume_with_an_evaluation_pending_reports_it(tmp_path: Path) -> None:
    cfg = TrainConfig(critic="nn", checkpoint_every=4, **SPREAD)
    full = Recorder(keep_checkpoint_at=4, dest=tmp_path / "at4.pt")
    train(cfg, tmp_path / "full", full)
    # Epoch 0 (after episode 4) had run 2 of its 3 episodes when the checkpoint was taken.
    assert full.evaluations_at[4] == 0
    resumed = Recorder()
    train(cfg, tmp_path / "resumed", resumed, resume=tmp_path / "at4.pt")
    assert resumed.evaluations == full.evaluations
    assert strip_time(resumed.episodes) == strip_time(full.episodes[4:])


@pytest.mark.slow
def test_resume_rejects_a_checkpoint_of_another_config(tmp_path: Path) -> None:
    cfg = TrainConfig(critic="nn", **{**SMALL, "steps": 100})
    train(cfg, tmp_path, NullReporter())
    with pytest.raises(ValueError, match="different config"):
        train(cfg.model_copy(update={"seed": 3}), tmp_path / "x", resume=tmp_path / "checkpoint.pt")


@pytest.mark.slow
def test_cancellation_stops_within_one_episode(tmp_path: Path) -> None:
    class StopAfter(Recorder):
        def should_stop(self) -> bool:
            return len(self.episodes) >= 3

    cfg = TrainConfig(critic="nn", **{**SMALL, "steps": 5000})
    rec = StopAfter()
    result = train(cfg, tmp_path, rec)
    assert result.stopped
    # Polled before every episode; one cycle may already be in flight when it flips.
    assert 3 <= len(rec.episodes) <= 3 + cfg.episodes_per_cycle
    assert rec.checkpoints[-1] == len(rec.episodes)


@pytest.mark.slow
def test_divergence_stops_with_a_clear_error_and_keeps_the_checkpoint(tmp_path: Path) -> None:
    class CorruptAfterFirstCheckpoint(Recorder):
        """Turns the critic's weights to inf once a good checkpoint exists (a blow-up)."""

        trainer: Trainer

        def checkpoint(self, path: Path, episode: int) -> None:
            super().checkpoint(path, episode)
            with torch.no_grad():
                next(self.trainer.agent.critic.parameters()).fill_(float("inf"))

    cfg = TrainConfig(critic="nn", checkpoint_every=2, **{**SMALL, "steps": 1000})
    rec = CorruptAfterFirstCheckpoint()
    trainer = Trainer(cfg, tmp_path, rec)
    rec.trainer = trainer
    with pytest.raises(TrainingDiverged, match="critic_loss became nan after 2 episodes"):
        trainer.run()
    trainer.close()
    good = load_checkpoint(tmp_path / "checkpoint.pt")
    assert good["episodes"] == 2
    assert all(torch.isfinite(v).all() for v in good["agent"]["critic"].values())


@pytest.mark.slow
def test_run_folder_reporter_writes_json_lines(tmp_path: Path) -> None:
    cfg = TrainConfig(critic="mc_dropout", **{**SMALL, "steps": 200})
    rep = RunFolderReporter(tmp_path)
    train(cfg, tmp_path, rep)
    rep.close()
    episodes = [json.loads(x) for x in (tmp_path / "episodes.jsonl").read_text().splitlines()]
    assert [e["episode"] for e in episodes] == [0, 1, 2, 3]
    assert (tmp_path / "grids.jsonl").read_text().count("\n") == 4


class KeepingFolder(RunFolderReporter):
    """A run folder that also keeps a copy of the checkpoint taken at ``keep_at`` episodes."""

    def __init__(self, out: Path, keep_at: int, dest: Path, **resume: int) -> None:
        super().__init__(out, **resume)
        self.keep_at, self.dest = keep_at, dest

    def checkpoint(self, path: Path, episode: int) -> None:
        super().checkpoint(path, episode)
        if episode == self.keep_at:
            shutil.copy(path, self.dest)


@pytest.mark.slow
def test_run_folder_resumed_with_an_evaluation_pending_lists_every_epoch_once(
    tmp_path: Path,
) -> None:
    cfg = TrainConfig(critic="nn", checkpoint_every=4, **SPREAD)
    out = tmp_path / "run"
    full = KeepingFolder(out, keep_at=4, dest=tmp_path / "at4.pt")
    train(cfg, out, full)
    full.close()
    before = (out / "evaluations.jsonl").read_text()
    state = load_checkpoint(tmp_path / "at4.pt")
    assert (state["episodes"], state["epoch"]) == (4, 0)  # epoch 0 (episode 4) still pending
    again = RunFolderReporter(out, resume_episode=4, resume_epoch=0)
    train(cfg, out, again, resume=tmp_path / "at4.pt")
    again.close()
    rows = [json.loads(x) for x in (out / "evaluations.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in rows] == [0, 1, 2]
    assert (out / "evaluations.jsonl").read_text() == before
    episodes = [json.loads(x)["episode"] for x in (out / "episodes.jsonl").read_text().splitlines()]
    assert episodes == list(range(12))


@pytest.mark.slow
def test_nn_learns_reach_2d(tmp_path: Path) -> None:
    """A working agent solves the planar Reach in a few thousand steps; a broken one cannot."""
    cfg = TrainConfig(
        task="reach_2d",
        critic="nn",
        hidden=128,
        steps=3000,
        eval_every=60,
        eval_episodes=20,
        seed=0,
    )
    result = train(cfg, tmp_path, NullReporter())
    assert result.final_test_success is not None and result.final_test_success >= 0.8


@pytest.mark.slow
def test_the_learners_burst_flushes_denormals_and_nothing_else_does(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """FTZ is on for every update and off again around it (the collector's MuJoCo is IEEE)."""
    from worker.core.ddpg import DDPG

    tiny = torch.tensor([1e-39])  # a float32 denormal: 0 once flushed
    seen: list[bool] = []
    update = DDPG.update

    def spy(self: DDPG, buffer: Any) -> dict[str, float]:
        seen.append(float(tiny * 1.0) == 0.0)
        return update(self, buffer)

    monkeypatch.setattr(DDPG, "update", spy)
    cfg = TrainConfig(critic="nn", pipeline=False, **{**SMALL, "steps": 300})
    trainer = Trainer(cfg, tmp_path, NullReporter())
    try:
        trainer.run()
        assert float(tiny * 1.0) != 0.0
    finally:
        trainer.close()
    assert len(seen) == 20 and all(seen)  # 2 bursts of 10: after cycles 1 and 2 of 3
