"""Episode replay buffer with hindsight relabelling (HER, Andrychowicz et al. 2017).

Episodes are stored whole so the ``future`` strategy can relabel a transition
with a goal achieved later in the same episode. Rewards are never stored: they
are recomputed at sampling time from (next achieved goal, goal, contact flag)
through the task's reward function, so a relabelled transition keeps the
obstacle penalty of eq. 10 (the contact flag belongs to the transition, not to
the goal).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

RewardFn = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


@dataclass
class Episode:
    """One rollout of ``T`` steps: ``obs``/``ag`` have ``T + 1`` rows, the rest ``T``."""

    obs: np.ndarray  # [T+1, obs_dim]
    ag: np.ndarray  # [T+1, goal_dim]
    g: np.ndarray  # [T, goal_dim]
    u: np.ndarray  # [T, act_dim]
    collision: np.ndarray  # [T] bool: contact with the obstacle after action t


class HERBuffer:
    """Ring buffer of whole episodes; samples HER-relabelled transition batches."""

    def __init__(
        self,
        capacity_transitions: int,
        horizon: int,
        obs_dim: int,
        goal_dim: int,
        act_dim: int,
        her_k: int,
        reward_fn: RewardFn,
    ) -> None:
        self.T = horizon
        self.size = max(1, capacity_transitions // horizon)
        self.future_p = 1.0 - 1.0 / (1.0 + her_k)
        self.reward_fn = reward_fn
        self.obs = np.zeros((self.size, horizon + 1, obs_dim), np.float32)
        self.ag = np.zeros((self.size, horizon + 1, goal_dim), np.float32)
        self.g = np.zeros((self.size, horizon, goal_dim), np.float32)
        self.u = np.zeros((self.size, horizon, act_dim), np.float32)
        self.collision = np.zeros((self.size, horizon), bool)
        self.n_stored = 0  # episodes ever stored (ring position = n_stored % size)

    @property
    def n_episodes(self) -> int:
        return min(self.n_stored, self.size)

    def store(self, ep: Episode) -> None:
        i = self.n_stored % self.size
        self.obs[i], self.ag[i], self.g[i] = ep.obs, ep.ag, ep.g
        self.u[i], self.collision[i] = ep.u, ep.collision
        self.n_stored += 1

    def sample(self, batch_size: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
        """A batch of transitions; a fraction ``future_p`` gets a future achieved goal."""
        n, T = self.n_episodes, self.T
        ep = rng.integers(0, n, batch_size)
        t = rng.integers(0, T, batch_size)
        g = self.g[ep, t].copy()
        her = rng.random(batch_size) < self.future_p
        # future index in (t, T]: an achieved goal strictly after the action.
        future = t + 1 + (rng.random(batch_size) * (T - t)).astype(np.int64)
        g[her] = self.ag[ep[her], future[her]]
        ag_next = self.ag[ep, t + 1]
        collision = self.collision[ep, t]
        return {
            "o": self.obs[ep, t],
            "o2": self.obs[ep, t + 1],
            "g": g,
            "u": self.u[ep, t],
            "r": self.reward_fn(ag_next, g, collision).astype(np.float32),
        }

    def state_dict(self) -> dict[str, Any]:
        n = self.n_episodes
        return {
            "n_stored": self.n_stored,
            "obs": self.obs[:n].copy(),
            "ag": self.ag[:n].copy(),
            "g": self.g[:n].copy(),
            "u": self.u[:n].copy(),
            "collision": self.collision[:n].copy(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        n = len(state["obs"])
        for name in ("obs", "ag", "g", "u", "collision"):
            getattr(self, name)[:n] = state[name]
        self.n_stored = int(state["n_stored"])


def synthetic_buffer(
    episodes: int,
    horizon: int,
    obs_dim: int,
    goal_dim: int,
    act_dim: int,
    seed: int = 0,
    goal_scale: float = 0.1,
) -> HERBuffer:
    """A buffer of random episodes with the Fetch tasks' sparse reward (threshold 0.05).

    For measuring and testing the update, whose cost and maths do not depend on the data.
    """
    rng = np.random.default_rng(seed)

    def reward(ag: np.ndarray, g: np.ndarray, _collision: np.ndarray) -> np.ndarray:
        return -(np.linalg.norm(ag - g, axis=-1) > 0.05).astype(np.float32)

    buf = HERBuffer(episodes * horizon, horizon, obs_dim, goal_dim, act_dim, 4, reward)
    for _ in range(episodes):
        buf.store(
            Episode(
                obs=rng.normal(size=(horizon + 1, obs_dim)).astype(np.float32),
                ag=rng.normal(scale=goal_scale, size=(horizon + 1, goal_dim)).astype(np.float32),
                g=rng.normal(scale=goal_scale, size=(horizon, goal_dim)).astype(np.float32),
                u=rng.uniform(-1, 1, (horizon, act_dim)).astype(np.float32),
                collision=np.zeros(horizon, bool),
            )
        )
    return buf
