"""Run configs and result records as the worker sends them, for tests that play the worker."""

from __future__ import annotations

from typing import Any

import httpx

#: A small valid config for tests in which nothing trains (no workers claim it).
TINY: dict[str, Any] = {"task": "reach_2d", "critic": "mc_dropout", "steps": 500}

#: A budget that real workers finish in seconds on a busy 2-core machine.
TRAINABLE: dict[str, Any] = {
    "task": "reach_2d",
    "critic": "mc_dropout",
    "steps": 300,
    "hidden": 64,
    "batch_size": 64,
    "n_candidates": 64,
    "grid_size": 8,
    "eval_every": 2,
    "eval_episodes": 2,
    "checkpoint_every": 2,
}
#: reach_2d episodes are 50 steps long.
HORIZON = 50


def create_runs(api: httpx.Client, n: int = 1, **body: Any) -> list[dict[str, Any]]:
    """Queue ``n`` runs (seeds 0..n-1) of ``TINY`` updated by ``body['config']``."""
    cfg = {**TINY, **body.pop("config", {})}
    resp = api.post("/runs", json={"config": cfg, "seeds": list(range(n)), **body})
    assert resp.status_code == 201, resp.text
    return resp.json()["runs"]


def episode_row(episode: int, steps_per_episode: int = 50, **extra: Any) -> dict[str, Any]:
    """A record with the keys of the episode schema (``worker.contract.records``)."""
    return {
        "episode": episode,
        "env_steps": steps_per_episode * (episode + 1),
        "success": float(episode % 2),
        "return": -50.0 + episode,
        "collisions": 0,
        "initial_pos": [1.3, 0.75, 0.42],
        "goal": [1.35, 0.8, 0.42],
        "score_mean": 0.1,
        "score_std": 0.01,
        "score_min": 0.0,
        "score_max": 0.2,
        "score_chosen": 0.2,
        "critic_loss": 0.5 / (episode + 1),
        "actor_loss": -1.0,
        "q_mean": -3.0,
        "sigma_mean": 0.2,
        "dropout_rates": None,
        "wall_time": 0.1 * episode,
        **extra,
    }


def eval_row(epoch: int, episode: int, env_steps: int, test_success: float) -> dict[str, Any]:
    """A record with the keys of the evaluation schema."""
    return {
        "epoch": epoch,
        "episode": episode,
        "env_steps": env_steps,
        "test_success": test_success,
        "safe_success": None,
        "test_return": -20.0,
    }


def grid_row(episode: int, values: list[list[float]], **extra: Any) -> dict[str, Any]:
    """A grid record with nested ``values`` (rows along y) over the unit square."""
    return {
        "episode": episode,
        "shape": [len(values), len(values[0])],
        "extent": [0.0, 1.0, 0.0, 1.0],
        "values": values,
        "height": 0.42,
        **extra,
    }
