"""critic=svi in the real training loop (reach_2d, small budgets): deterministic runs,
uncertainty grids and argmax goal selection from its sampled networks, resumable checkpoints."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.worker.core.test_train import SMALL, Recorder, strip_time
from worker.contract.config import TrainConfig
from worker.contract.grids import decode_grid_values
from worker.core.train import train


@pytest.mark.slow
def test_svi_runs_are_deterministic_and_draw_uncertainty_grids(tmp_path: Path) -> None:
    cfg = TrainConfig(critic="svi", **{**SMALL, "steps": 300})
    assert cfg.goal_selection == "argmax"
    a, b = Recorder(), Recorder()
    train(cfg, tmp_path / "a", a)
    train(cfg, tmp_path / "b", b)
    assert strip_time(a.episodes) == strip_time(b.episodes)
    assert a.evaluations == b.evaluations
    assert [g["values_b64"] for g in a.grids] == [g["values_b64"] for g in b.grids]
    assert a.grids
    v = decode_grid_values(a.grids[-1]["values_b64"], tuple(a.grids[-1]["shape"]))
    assert np.all(np.isfinite(v)) and np.all(v >= 0) and np.ptp(v) > 0
    sigmas = [e["sigma_mean"] for e in a.episodes if e.get("sigma_mean") is not None]
    assert sigmas and min(sigmas) > 0


@pytest.mark.slow
def test_svi_resume_equals_uninterrupted_training(tmp_path: Path) -> None:
    cfg = TrainConfig(critic="svi", checkpoint_every=4, **{**SMALL, "steps": 500})
    full = Recorder(keep_checkpoint_at=4, dest=tmp_path / "at4.pt")
    train(cfg, tmp_path / "full", full)
    resumed = Recorder()
    train(cfg, tmp_path / "resumed", resumed, resume=tmp_path / "at4.pt")
    assert strip_time(resumed.episodes) == strip_time(full.episodes[4:])
    assert resumed.evaluations == [e for e in full.evaluations if e["episode"] > 4]
