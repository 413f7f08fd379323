"""Goal distributions and the vectorised sparse rewards of the Fetch tasks.

:class:`GoalDistribution` is a numpy replica of gymnasium-robotics'
``BaseFetchEnv._sample_goal`` (``fetch_env.py``), extended by the paper's two
Reach variants (the horizontal plane of Section V-A and the obstacle of
Section V-C). It draws from a caller's generator so that candidate goals for
uncertainty-based sampling (Section IV-A) come from exactly the distribution the
environment itself samples test goals from. For ``n = 1`` it consumes the random
stream in the same order as the environment, so with equal generator states the
two return the same goal bit for bit.

:func:`sparse_reward` is eq. 10, ``r = -alpha1 [d > delta] - alpha2 [max f > 0]``;
with ``alpha1 = 1, alpha2 = 0`` it is the plain Fetch reward ``-(d > threshold)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

#: Height range added to pick-and-place goals that are "in the air" (fetch_env.py).
AIR_HEIGHT = 0.45
#: Probability that a pick-and-place goal is in the air (fetch_env.py).
AIR_PROB = 0.5


@dataclass(frozen=True)
class GoalDistribution:
    """The goal distribution of one Fetch environment.

    Reach (``has_object=False``): ``initial_gripper_xpos + U(-r, r)^3``.
    Object tasks: ``initial_gripper_xpos + U(-r, r)^3 + target_offset`` with
    ``z = height_offset``, plus ``U(0, 0.45)`` on ``z`` with probability 0.5 when
    ``target_in_the_air``. ``fixed_z`` puts every goal on the plane of a 2-D task;
    goals inside ``exclude_low..exclude_high`` (an obstacle) are redrawn.
    """

    center: np.ndarray  # [3] initial gripper position
    target_range: float
    target_offset: np.ndarray  # [3], added only for object tasks (as the env does)
    has_object: bool
    height_offset: float | None = None  # object tasks: z of the object on the table
    target_in_the_air: bool = False  # object tasks: pick-and-place's mid-air goals
    fixed_z: float | None = None  # 2-D tasks: the plane
    exclude_low: np.ndarray | None = None  # [3] obstacle box, goals inside are redrawn
    exclude_high: np.ndarray | None = None

    @classmethod
    def from_env(cls, env: Any) -> GoalDistribution:
        """Read the distribution's parameters off an (unwrapped) Fetch env (gymnasium-robotics'
        envs are untyped: their attributes are read as they are)."""
        u = getattr(env, "unwrapped", env)
        has_object = bool(u.has_object)
        obstacle = getattr(u, "obstacle_box", None)
        return cls(
            center=np.array(u.initial_gripper_xpos[:3], dtype=np.float64),
            target_range=float(u.target_range),
            target_offset=np.broadcast_to(np.asarray(u.target_offset, np.float64), (3,)).copy(),
            has_object=has_object,
            height_offset=float(u.height_offset) if has_object else None,
            target_in_the_air=bool(u.target_in_the_air) if has_object else False,
            fixed_z=getattr(u, "plane_z", None),
            exclude_low=None if obstacle is None else obstacle[0],
            exclude_high=None if obstacle is None else obstacle[1],
        )

    # -- bounds --------------------------------------------------------------
    @property
    def low(self) -> np.ndarray:
        """[3] lower corner of the goal region (support of the distribution)."""
        lo = self.center - self.target_range
        if self.has_object:
            lo = lo + self.target_offset
            lo[2] = self.height_offset
        if self.fixed_z is not None:
            lo[2] = self.fixed_z
        return lo

    @property
    def high(self) -> np.ndarray:
        """[3] upper corner of the goal region."""
        hi = self.center + self.target_range
        if self.has_object:
            assert self.height_offset is not None, "object tasks have the table's height"
            hi = hi + self.target_offset
            hi[2] = self.height_offset + (AIR_HEIGHT if self.target_in_the_air else 0.0)
        if self.fixed_z is not None:
            hi[2] = self.fixed_z
        return hi

    # -- sampling ------------------------------------------------------------
    def _draw(self, n: int, rng: np.random.Generator) -> np.ndarray:
        r = self.target_range
        goal = self.center + rng.uniform(-r, r, size=(n, 3))
        if self.has_object:
            goal += self.target_offset
            goal[:, 2] = self.height_offset
            if self.target_in_the_air:
                in_air = rng.uniform(size=n) < AIR_PROB
                goal[:, 2] += np.where(in_air, rng.uniform(0, AIR_HEIGHT, size=n), 0.0)
        if self.fixed_z is not None:
            goal[:, 2] = self.fixed_z
        return goal

    def inside_exclusion(self, goals: np.ndarray) -> np.ndarray:
        """[n] bool: goals strictly inside the excluded (obstacle) box."""
        if self.exclude_low is None:
            return np.zeros(len(goals), dtype=bool)
        return np.all((goals > self.exclude_low) & (goals < self.exclude_high), axis=-1)

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """[n, 3] goals drawn from the environment's own goal distribution."""
        goals = self._draw(n, rng)
        bad = self.inside_exclusion(goals)
        while bad.any():
            idx = np.flatnonzero(bad)
            goals[idx] = self._draw(len(idx), rng)
            bad[idx] = self.inside_exclusion(goals[idx])
        return goals


def sparse_reward(
    achieved: np.ndarray,
    desired: np.ndarray,
    collision: np.ndarray | bool | None,
    threshold: float,
    alpha1: float = 1.0,
    alpha2: float = 0.0,
) -> np.ndarray:
    """Eq. 10: ``-alpha1 * [d(achieved, desired) > delta] - alpha2 * [collision]``.

    Vectorised over leading dimensions (``[B, 3]`` -> ``[B]``), float32. With
    ``alpha1 = 1`` and ``alpha2 = 0`` this equals the Fetch env's sparse
    ``compute_reward``. ``collision`` is the stored per-step contact flag
    ``max f_contact > 0``; it may be ``None`` only when ``alpha2 == 0``.
    """
    d = np.linalg.norm(np.asarray(achieved) - np.asarray(desired), axis=-1)
    far = (d > threshold).astype(np.float32)
    r = -far if alpha1 == 1.0 else -np.float32(alpha1) * far
    if alpha2 != 0.0:
        if collision is None:
            raise ValueError("collision flags are required for the obstacle reward (eq. 10)")
        hit = np.broadcast_to(np.asarray(collision, dtype=bool), d.shape)
        r = r - np.float32(alpha2) * hit.astype(np.float32)
    return np.asarray(r, dtype=np.float32)
