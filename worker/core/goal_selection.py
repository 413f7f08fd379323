"""Uncertainty-based sampling of the goal to explore (paper Section IV-A).

At an episode's reset, N candidate goals g_i are drawn from the environment's
own goal distribution, each paired with the initial observation s_0 and the
actor's action a_i = pi(s_0, g_i), and scored by the critic's predictive
standard deviation sigma(Q | s_0, g_i, a_i).
"""

from __future__ import annotations

import numpy as np

from worker.contract.config import GoalSelection


def select_goal(scores: np.ndarray, rule: GoalSelection, rng: np.random.Generator) -> int:
    """Index of the chosen candidate.

    - ``argmax``: the candidate with the highest predictive variance (the
      paper's rule, ``argmax_i sigma^2``; same as the highest sigma).
    - ``proportional``: sampled with probability sigma_i / sum_j sigma_j, as in
      Value Disagreement Sampling (Zhang et al. 2020); uniform if all are 0.
    - ``uniform``: every candidate equally likely (the baseline).
    """
    n = len(scores)
    if rule == "argmax":
        return int(np.argmax(scores))
    if rule == "proportional":
        s = np.clip(np.nan_to_num(scores.astype(np.float64), nan=0.0), 0.0, None)
        total = s.sum()
        if total <= 0.0:
            return int(rng.integers(n))
        # Inverse-CDF draw: one uniform number, robust to tiny rounding in the sum.
        idx = int(np.searchsorted(np.cumsum(s), rng.random() * total, side="right"))
        return min(idx, n - 1)
    if rule == "uniform":
        return int(rng.integers(n))
    raise ValueError(f"goal_selection: unknown rule {rule!r}")


def score_summary(scores: np.ndarray, chosen: int) -> dict[str, float | None]:
    """Summary statistics of the candidate scores recorded with each episode."""
    return {
        "score_mean": float(scores.mean()),
        "score_std": float(scores.std()),
        "score_min": float(scores.min()),
        "score_max": float(scores.max()),
        "score_chosen": float(scores[chosen]),
    }
