"""The plain DDPG critic (eq. 3)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from worker.core.critics.base import Critic, check_input, mlp_dims
from worker.core.precision import full_precision


class NNCritic(Critic):
    """The plain DDPG critic: a deterministic MLP, one sample ``[1, B]`` (eq. 3)."""

    def __init__(self, in_dim: int, hidden: int = 256, layers: int = 3) -> None:
        super().__init__()
        self.in_dim = in_dim
        self.n_samples = 1
        self.linears = nn.ModuleList(nn.Linear(i, o) for i, o in mlp_dims(in_dim, hidden, layers))

    def forward(
        self,
        x: Tensor,
        samples: int = 1,
        *,
        noise: Sequence[Tensor] | None = None,
        generator: torch.Generator | None = None,
        shared_masks: bool = False,
    ) -> Tensor:
        check_input(x, self.in_dim)
        first, *hidden, out = self.linears
        # ReLU in place on each GEMM's fresh output (a GEMM's backward needs its inputs, not
        # its output): one activation buffer less per layer.
        h = full_precision(F.linear, x, first.weight, first.bias).relu_()
        for lin in hidden:
            h = lin(h).relu_()
        return full_precision(F.linear, h, out.weight, out.bias).view(1, -1)
