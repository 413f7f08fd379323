"""The deterministic DDPG policy pi(s, g) (paper II-A, IV-A).

The paper keeps the actor a plain network: it runs at every environment step, where a BNN's
extra passes would cost more than they gain (paper IV-A, Table I). Architecture as in
DDPG+HER (Andrychowicz et al. 2017): ``cfg.layers`` hidden layers of ``cfg.hidden`` ReLU
units and a tanh output scaled by the maximum action (1.0 for the Fetch tasks).

The actor loss of DDPG+HER is ``-E[Q(s, g, pi(s, g))] + action_l2 * E[(pi / max_action)^2]``:
the L2 penalty is on the actor's output actions divided by ``max_action`` (the "pre-scaled"
actions, i.e. the tanh output); ``worker.core.ddpg``'s update adds it as ``mean(a^2)``, which
is the same for the ``max_action`` of 1.0 that every task uses.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from typing import TYPE_CHECKING, cast

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from worker.core.precision import full_precision

if TYPE_CHECKING:
    from worker.contract.config import TrainConfig

__all__ = ["Actor", "make_actor"]


class Actor(nn.Module):
    """MLP ``[B, obs+goal] -> actions [B, act_dim]`` in ``[-max_action, max_action]``."""

    def __init__(
        self,
        in_dim: int,
        act_dim: int,
        hidden: int = 256,
        layers: int = 3,
        max_action: float = 1.0,
    ) -> None:
        super().__init__()
        self.in_dim = in_dim
        self.act_dim = act_dim
        self.max_action = float(max_action)
        dims = [in_dim] + [hidden] * layers
        self.hidden_layers = nn.ModuleList(nn.Linear(i, o) for i, o in itertools.pairwise(dims))
        self.out = nn.Linear(hidden, act_dim)

    @property
    def linear_layers(self) -> list[nn.Linear]:
        """Every linear layer, input first (``nn.ModuleList`` is typed as holding any Module)."""
        return [*cast("Sequence[nn.Linear]", self.hidden_layers), self.out]

    def forward(self, x: Tensor) -> Tensor:
        """Actions ``max_action * tanh(MLP(x))``; x is ``[B, in]`` (or ``[in]``)."""
        first, *hidden = self.hidden_layers
        # ReLU in place on each GEMM's fresh output (see worker.core.critics.NNCritic.forward).
        h = full_precision(F.linear, x, first.weight, first.bias).relu_()
        for lin in hidden:
            h = lin(h).relu_()
        out = full_precision(F.linear, h, self.out.weight, self.out.bias)
        return self.max_action * torch.tanh(out)


def make_actor(cfg: TrainConfig, obs_goal_dim: int, act_dim: int, max_action: float = 1.0) -> Actor:
    """The policy for inputs of width ``obs_goal_dim`` (normalised obs + goal)."""
    return Actor(obs_goal_dim, act_dim, cfg.hidden, cfg.layers, max_action)
