"""The tasks of the paper behind one interface, :class:`Task` (see docs/architecture.md).

=====================  ==========================================  =======
task                   environment                                 horizon
=====================  ==========================================  =======
``reach``              ``FetchReach-v4``                           50
``push``               ``FetchPush-v4``                            50
``slide``              ``FetchSlide-v4``                           50
``pick_and_place``     ``FetchPickAndPlace-v4``                    50
``reach_2d``           Reach on a horizontal plane (Section V-A)   50
``reach_obstacle``     Reach with a box obstacle (V-C, eq. 10)     100
``reach_obstacle_2d``  both                                        100
=====================  ==========================================  =======

The Fetch tasks are gymnasium-robotics' own environments, unchanged; the
variants are :class:`worker.core.envs.fetch_variants.FetchReachVariantEnv`.
"""

from __future__ import annotations

import contextlib
import io
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

# gymnasium-robotics prints a notice about its Adroit environments (which this
# project does not use) to stderr at import; keep it out of every run's log.
with contextlib.redirect_stderr(io.StringIO()):
    import gymnasium_robotics

from worker.contract.config import TrainConfig
from worker.core.envs.fetch_variants import FetchReachVariantEnv, obstacle_xml
from worker.core.envs.goals import GoalDistribution, sparse_reward

gym.register_envs(gymnasium_robotics)

__all__ = [
    "ENV_IDS",
    "FetchReachVariantEnv",
    "GoalDistribution",
    "Task",
    "make_task",
    "obstacle_xml",
    "sparse_reward",
]

#: Gymnasium id of each task.
ENV_IDS: dict[str, str] = {
    "reach": "FetchReach-v4",
    "push": "FetchPush-v4",
    "slide": "FetchSlide-v4",
    "pick_and_place": "FetchPickAndPlace-v4",
    "reach_2d": "ugarl/FetchReach2D-v0",
    "reach_obstacle": "ugarl/FetchReachObstacle-v0",
    "reach_obstacle_2d": "ugarl/FetchReachObstacle2D-v0",
}
HORIZON = 50
OBSTACLE_HORIZON = 100  # Section V-C: "increased from 50 to 100"


@dataclass
class Task:
    """One goal-conditioned task: the env, its horizon, goal region, and HER reward."""

    env: gym.Env  # goal env, dict obs (observation, achieved_goal, desired_goal)
    max_steps: int  # horizon T
    goal_low: np.ndarray  # [3] bounds of the goal region (for grids)
    goal_high: np.ndarray  # [3]
    planar: bool
    obstacle: np.ndarray | None  # [x0, x1, y0, y1] footprint, obstacle tasks only
    name: str = ""
    plane_z: float | None = None  # z of the plane (2-D tasks)
    distance_threshold: float = 0.05  # delta of eq. 10 / the Fetch success threshold
    alpha1: float = 1.0  # eq. 10; 1 for the plain tasks
    alpha2: float = 0.0  # eq. 10; 0 for the tasks without an obstacle
    goals: GoalDistribution | None = field(default=None, repr=False)

    @property
    def has_obstacle(self) -> bool:
        return self.obstacle is not None

    def sample_goals(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """[n, 3] goals from the env's own goal distribution (candidates of Section IV-A)."""
        assert self.goals is not None
        return self.goals.sample(n, rng)

    def set_goal(self, goal: np.ndarray) -> dict[str, np.ndarray]:
        """Replace the current episode's goal (after ``reset``); return a fresh observation.

        Moves the target site too, so renders show the chosen goal.
        """
        u: Any = self.env.unwrapped  # a gymnasium-robotics Fetch env: untyped attributes
        goal = np.array(goal, dtype=np.float64).reshape(3)
        u.goal = goal
        u._render_callback()  # moves the "target0" site to the goal
        return u._get_obs()

    def reward(
        self, achieved: np.ndarray, desired: np.ndarray, collision: np.ndarray | None
    ) -> np.ndarray:
        """[B] float32 rewards for HER relabelling.

        Obstacle tasks: eq. 10, ``-alpha1 [d > delta] - alpha2 [collision]`` with the
        transition's stored contact flag (which relabelling must keep: the contact
        happened whatever the goal). Other tasks: the env's ``-(d > threshold)``;
        ``collision`` is ignored.
        """
        return sparse_reward(
            achieved, desired, collision, self.distance_threshold, self.alpha1, self.alpha2
        )

    def close(self) -> None:
        self.env.close()


def make_task(cfg: TrainConfig) -> Task:
    """Build the task of ``cfg.task``, seeded with ``cfg.seed`` (env reset and action space)."""
    env_id = ENV_IDS[cfg.task]
    if cfg.task in ("reach", "push", "slide", "pick_and_place"):
        env = gym.make(env_id)
        horizon = HORIZON
    elif cfg.task == "reach_2d":
        env = gym.make(env_id, planar_height=cfg.planar_height)
        horizon = HORIZON
    else:
        horizon = OBSTACLE_HORIZON
        env = gym.make(
            env_id,
            planar_height=cfg.planar_height,
            obstacle_pos=tuple(cfg.obstacle_pos),
            obstacle_size=tuple(cfg.obstacle_size),
            alpha1=cfg.alpha1,
            alpha2=cfg.alpha2,
            delta=cfg.delta,
            horizon=horizon,
            max_episode_steps=horizon,
        )
    assert env.spec is not None and env.spec.max_episode_steps == horizon
    u: Any = env.unwrapped  # a gymnasium-robotics Fetch env: untyped attributes
    obstacle = None
    if cfg.has_obstacle:
        lo, hi = u.obstacle_box
        if cfg.planar and not lo[2] <= u.plane_z <= hi[2]:
            env.close()
            raise ValueError(
                f"obstacle_pos/obstacle_size: the obstacle spans z {lo[2]:.3f}..{hi[2]:.3f} "
                f"and misses the plane z = {u.plane_z:.3f} of task {cfg.task}"
            )
        obstacle = np.array([lo[0], hi[0], lo[1], hi[1]])
    env.reset(seed=cfg.seed)
    env.action_space.seed(cfg.seed)
    goals = GoalDistribution.from_env(u)
    return Task(
        env=env,
        max_steps=horizon,
        goal_low=goals.low,
        goal_high=goals.high,
        planar=cfg.planar,
        obstacle=obstacle,
        name=cfg.task,
        plane_z=getattr(u, "plane_z", None),
        distance_threshold=float(u.distance_threshold),
        alpha1=cfg.alpha1 if cfg.has_obstacle else 1.0,
        alpha2=cfg.alpha2 if cfg.has_obstacle else 0.0,
        goals=goals,
    )
