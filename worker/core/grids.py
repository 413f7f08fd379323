"""Uncertainty grids: sigma of Q over a regular grid of goals (paper Figs. 3a, 5a).

The grid spans the task's goal region in x and y on a horizontal plane: the
task's plane for the 2-D tasks, the initial gripper height for the 3-D ones.
Every cell is the goal of the state ``(s_0, g)`` with the actor's action,
scored exactly like the candidate goals of uncertainty-based sampling.
"""

from __future__ import annotations

import numpy as np
import torch

from worker.contract.config import TrainConfig
from worker.contract.grids import encode_grid_values
from worker.contract.records import Record
from worker.core.ddpg import Policy
from worker.core.envs import Task


def grid_goals(task: Task, size: int, height: float) -> tuple[np.ndarray, list[float]]:
    """``[size * size, 3]`` goals, row-major with rows along y, and the extent."""
    x = np.linspace(task.goal_low[0], task.goal_high[0], size)
    y = np.linspace(task.goal_low[1], task.goal_high[1], size)
    gx, gy = np.meshgrid(x, y)  # [rows=y, cols=x]
    goals = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, height)], axis=1)
    return goals.astype(np.float32), [float(x[0]), float(x[-1]), float(y[0]), float(y[-1])]


def uncertainty_grid(
    policy: Policy,
    task: Task,
    cfg: TrainConfig,
    o0: np.ndarray,
    initial_pos: np.ndarray,
    goal: np.ndarray,
    episode: int,
    generator: torch.Generator,
) -> Record:
    """The grid record of ``worker.core.reporting`` for one episode's reset."""
    height = float(initial_pos[2])
    goals, extent = grid_goals(task, cfg.grid_size, height)
    sigma = policy.goal_uncertainty(o0, goals, generator).reshape(cfg.grid_size, cfg.grid_size)
    return {
        "episode": episode,
        "shape": [cfg.grid_size, cfg.grid_size],
        "extent": extent,
        "height": height,
        "values_b64": encode_grid_values(sigma),
        "initial_pos": [float(initial_pos[0]), float(initial_pos[1])],
        "goal": [float(goal[0]), float(goal[1])],
        "obstacle": None if task.obstacle is None else [float(v) for v in task.obstacle],
    }
