"""Running mean/std normalisation of observations and goals (DDPG+HER practice)."""

from __future__ import annotations

from typing import Any

import numpy as np


class Normalizer:
    """Running statistics in float64; normalised values are clipped to ``+-clip``.

    ``std`` is floored at ``eps`` so constant features (e.g. the fixed height of
    ``reach_2d``) do not blow up after normalisation.
    """

    def __init__(self, size: int, eps: float = 1e-2, clip: float = 5.0) -> None:
        self.size = size
        self.eps = eps
        self.clip = clip
        self.sum = np.zeros(size, np.float64)
        self.sumsq = np.zeros(size, np.float64)
        self.count = 0
        self.mean = np.zeros(size, np.float32)
        self.std = np.ones(size, np.float32)

    def update(self, x: np.ndarray) -> None:
        x = np.asarray(x, np.float64).reshape(-1, self.size)
        self.sum += x.sum(0)
        self.sumsq += np.square(x).sum(0)
        self.count += x.shape[0]
        mean = self.sum / self.count
        var = np.maximum(self.eps**2, self.sumsq / self.count - np.square(mean))
        self.mean = mean.astype(np.float32)
        self.std = np.sqrt(var).astype(np.float32)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return np.clip((x - self.mean) / self.std, -self.clip, self.clip).astype(np.float32)

    def state_dict(self) -> dict[str, Any]:
        return {"sum": self.sum.copy(), "sumsq": self.sumsq.copy(), "count": self.count}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.sum = np.array(state["sum"], np.float64)
        self.sumsq = np.array(state["sumsq"], np.float64)
        self.count = int(state["count"])
        if self.count:
            self.update(np.zeros((0, self.size)))
        else:
            self.mean = np.zeros(self.size, np.float32)
            self.std = np.ones(self.size, np.float32)
