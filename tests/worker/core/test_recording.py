"""The Rerun recording, read back with Rerun's own dataframe reader."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.support.recordings import column, read
from worker.contract.config import TrainConfig
from worker.core import recording
from worker.core.envs import make_task
from worker.core.recording import Recorder, colours
from worker.core.replay import Episode
from worker.core.train import train

ENTITIES = (
    "/world/train/gripper",
    "/world/train/initial_pos",
    "/world/train/candidates",
    "/world/train/goal",
    "/world/train/contacts",
    "/world/eval/gripper",
    "/world/eval/goal",
    "/world/eval/contacts",
    "/world/uncertainty",
    "/uncertainty/sigma",
    "/metrics/success",
    "/metrics/safe_success",
)


def cfg(**kw: object) -> TrainConfig:
    base = dict(
        task="reach_obstacle_2d",
        critic="mc_dropout",
        steps=600,
        n_candidates=40,
        grid_size=8,
        eval_every=2,
        eval_episodes=2,
        checkpoint_every=2,
        updates_per_cycle=5,
        batch_size=32,
        hidden=32,
    )
    return TrainConfig.model_validate({**base, **kw})


def test_default_record_mode_per_task() -> None:
    assert TrainConfig(task="reach_2d").record == "all"
    assert TrainConfig(task="reach_obstacle").record == "all"
    assert TrainConfig(task="push").record == "evaluations"
    assert TrainConfig(task="push", record="off").record == "off"


@pytest.mark.slow
def test_a_short_run_records_every_documented_entity(tmp_path: Path) -> None:
    c = cfg()
    train(c, tmp_path)
    path = tmp_path / "recording.rrd"
    episodes = c.steps // 100
    for entity in ENTITIES:
        index = "eval_episode" if entity.startswith("/world/eval") else "episode"
        rows = read(path, entity, index)
        assert rows, f"{entity} missing"
    strips = column(read(path, "/world/train/gripper"), "strips")
    assert len(strips) == episodes  # one trajectory per recorded episode
    assert all(len(s[0]) == 101 for s in strips)  # T + 1 positions
    assert column(read(path, "/world/train/gripper"), "episode") == list(range(episodes))
    candidates = column(read(path, "/world/train/candidates"), "positions")
    assert [len(p) for p in candidates] == [c.n_candidates] * episodes
    evals = column(read(path, "/world/eval/gripper", "eval_episode"), "eval_episode")
    assert evals == list(range(c.eval_episodes * episodes // c.eval_every))
    static = read(path, "/world/obstacle", None)
    centre = column(static, "centers")[0][0]
    np.testing.assert_allclose(centre, c.obstacle_pos, atol=1e-6)
    assert not (tmp_path / "recording-segments").exists()


def test_a_scripted_collision_is_a_contact_point(tmp_path: Path) -> None:
    c = cfg()
    task = make_task(c)
    obs, _ = task.env.reset(seed=0)
    start = obs["achieved_goal"]
    target = np.array([c.obstacle_pos[0], 0.88, start[2]])  # straight through the box (+y)
    task.set_goal(target)
    observations, flags = [obs["observation"]], []
    for _ in range(40):
        a = np.zeros(4, np.float32)
        a[:3] = np.clip((target - obs["achieved_goal"]) * 20.0, -1, 1)
        obs, _, _, _, info = task.env.step(a)
        observations.append(obs["observation"])
        flags.append(bool(info["collision"]))
    task.close()
    o = np.array(observations, np.float32)
    collision = np.array(flags)
    assert collision.sum() >= 5
    ep = Episode(obs=o, ag=o[:, :3], g=np.zeros((40, 3)), u=np.zeros((40, 4)), collision=collision)
    rec = Recorder(c, tmp_path, "scripted")
    row = {"episode": 0, "env_steps": 40, "initial_pos": start.tolist(), "goal": target.tolist()}
    rec.training_episode(row, ep, None)
    rec.checkpoint(1)
    rec.close()
    points = column(read(tmp_path / "recording.rrd", "/world/train/contacts"), "positions")[0]
    np.testing.assert_allclose(points, o[1:, :3][collision], atol=1e-6)


@pytest.mark.slow
def test_a_resumed_run_continues_the_recording_once(tmp_path: Path) -> None:
    first = cfg(steps=400)
    train(first, tmp_path)
    # Leftovers of a process killed after the checkpoint must not reach the recording.
    (tmp_path / "recording-segments").mkdir()
    (tmp_path / "recording-segments" / "000000004.rrd").write_bytes(b"torn")
    train(cfg(steps=800), tmp_path, resume=tmp_path / "checkpoint.pt")
    episodes = column(read(tmp_path / "recording.rrd", "/world/train/gripper"), "episode")
    assert episodes == list(range(8))


def test_colours_span_viridis() -> None:
    got = colours(np.array([0.0, 0.5, 1.0, np.nan]))
    np.testing.assert_array_equal(got[0], [68, 1, 84])
    np.testing.assert_array_equal(got[2], [253, 231, 37])
    np.testing.assert_array_equal(got[3], [68, 1, 84])  # not finite: the low end
    assert got.dtype == np.uint8


@pytest.mark.slow
def test_off_writes_no_recording(tmp_path: Path) -> None:
    train(cfg(steps=200, record="off"), tmp_path)
    assert not (tmp_path / "recording.rrd").exists()


@pytest.mark.slow
def test_checkpoints_do_not_leak_threads(tmp_path: Path) -> None:
    """A 300k-step run checkpoints ~120 times in one long-lived worker: threads stay bounded."""
    import os

    def threads() -> int:
        return len(os.listdir("/proc/self/task"))

    rec = Recorder(cfg(), tmp_path, "many-checkpoints")
    before = threads()
    for episode in range(12):
        rec.evaluation({"episode": episode, "env_steps": 100 * episode, "test_success": 0.5})
        rec.checkpoint(episode + 1)
    grown = threads() - before
    rec.close()
    assert grown <= 2, f"{grown} threads more after 12 checkpoints"
    rows = read(tmp_path / "recording.rrd", "/metrics/test_success", "episode")
    assert column(rows, "episode") == list(range(12))


def test_the_appended_recording_holds_what_rerun_merges_from_its_segments(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The reference is Rerun's own ``rrd merge`` of the same segments, compared by Rerun."""
    kept: list[Path] = []
    real = recording.append

    def keep(segment: Path, dest: Path) -> None:
        kept.append(tmp_path / f"kept-{len(kept)}.rrd")
        kept[-1].write_bytes(segment.read_bytes())
        real(segment, dest)

    monkeypatch.setattr(recording, "append", keep)
    out = tmp_path / "run"
    rec = Recorder(cfg(), out, "appended")
    for episode in range(6):
        rec.evaluation({"episode": episode, "env_steps": 100 * episode, "test_success": 0.5})
        if episode % 2:
            rec.checkpoint(episode + 1)
    rec.close()
    assert len(kept) == 3
    merged = tmp_path / "merged.rrd"
    recording._rrd("merge", *map(str, kept), "-o", str(merged))
    recording._rrd("compare", str(merged), str(out / "recording.rrd"))  # raises if they differ
    rows = read(out / "recording.rrd", "/metrics/test_success", "episode")
    assert column(rows, "episode") == list(range(6))


def test_chunks_are_cut_at_checkpoints_not_on_a_timer(tmp_path: Path) -> None:
    """Rows logged a quarter second apart (Rerun's timer would cut a chunk after each one)
    share one chunk per entity: a long run's recording stays several times smaller."""
    import time

    rec = Recorder(cfg(), tmp_path, "chunks")
    for episode in range(4):
        rec.evaluation({"episode": episode, "env_steps": 100 * episode, "test_success": 0.5})
        time.sleep(0.25)
    rec.checkpoint(4)
    rec.close()
    stats = recording._rrd("stats", str(tmp_path / "recording.rrd"))
    assert "/metrics/test_success: 1\n" in stats, stats  # its chunks: one of four rows
