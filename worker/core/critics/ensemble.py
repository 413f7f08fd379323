"""Deep Ensemble critic (Lakshminarayanan et al. 2017; paper IV-A, eqs. 8, 9).

The M members' weights are batched as ``[M, in, out]`` and a forward runs ``baddbmm``:
one kernel per layer for all members, and one Adam tensor per layer instead of M.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import Tensor, nn

from worker.core.critics.base import Critic, check_input, mlp_dims
from worker.core.precision import full_precision


class EnsembleCritic(Critic):
    """Deep Ensemble critic (Lakshminarayanan et al. 2017; paper IV-A, eqs. 8, 9).

    M independently initialised MLPs held as ONE module: layer k has a weight ``[M, in, out]``
    and a bias ``[M, 1, out]``, and a forward is one ``baddbmm`` per layer for all members.
    Member m's parameters are ``weights[k][m]`` (= ``nn.Linear.weight.T``) and
    ``biases[k][m, 0]``. Each member is initialised like ``nn.Linear``: weight and bias
    i.i.d. U(-1/sqrt(fan_in), 1/sqrt(fan_in)) (kaiming-uniform with a = sqrt(5)), drawn
    independently per member.
    """

    def __init__(self, in_dim: int, hidden: int = 256, layers: int = 3, members: int = 5) -> None:
        super().__init__()
        if members < 1:
            raise ValueError(f"ensemble needs at least one member, got {members}")
        self.in_dim = in_dim
        self.members = members
        self.n_samples = members
        dims = mlp_dims(in_dim, hidden, layers)
        self.weights = nn.ParameterList(torch.empty(members, i, o) for i, o in dims)
        self.biases = nn.ParameterList(torch.empty(members, 1, o) for _, o in dims)
        self.reset_parameters()

    @torch.no_grad()
    def reset_parameters(self) -> None:
        """nn.Linear's init, independently for every member (i.i.d. draws of the same law)."""
        for w, b in zip(self.weights, self.biases, strict=True):
            bound = 1.0 / math.sqrt(w.shape[1])
            w.uniform_(-bound, bound)
            b.uniform_(-bound, bound)

    @classmethod
    def from_sequentials(cls, mlps: Sequence[nn.Sequential]) -> EnsembleCritic:
        """An ensemble whose member m has the weights of ``mlps[m]`` (Linear/ReLU stacks)."""
        linears = [[mod for mod in mlp if isinstance(mod, nn.Linear)] for mlp in mlps]
        first = linears[0]
        ens = cls(first[0].in_features, first[0].out_features, len(first) - 1, len(mlps))
        with torch.no_grad():
            for k, (w, b) in enumerate(zip(ens.weights, ens.biases, strict=True)):
                w.copy_(torch.stack([lins[k].weight.t() for lins in linears]))
                b.copy_(torch.stack([lins[k].bias.view(1, -1) for lins in linears]))
        return ens

    def member(self, m: int) -> nn.Sequential:
        """A standalone copy of member m as an ``nn.Sequential`` (for tests and export)."""
        mods: list[nn.Module] = []
        for k, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            lin = nn.Linear(w.shape[1], w.shape[2])
            with torch.no_grad():
                lin.weight.copy_(w[m].t())
                lin.bias.copy_(b[m, 0])
            mods.append(lin)
            if k < len(self.weights) - 1:
                mods.append(nn.ReLU())
        return nn.Sequential(*mods)

    def forward_member(self, x: Tensor, m: int) -> Tensor:
        """Q of member m alone ``[1, B]`` for ``x`` ``[B, in]``: 1/M of the full forward.

        Used for the actor's loss, where the gradient of one uniformly drawn member is an
        unbiased estimate of the gradient of the ensemble's predictive mean (eq. 8).
        """
        check_input(x, self.in_dim)
        h = x
        last = len(self.weights) - 1
        for k, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            # The first and the output layer stay float32 (worker.core.precision).
            exact = k in (0, last)
            h = full_precision(torch.addmm, b[m], h, w[m]) if exact else torch.addmm(b[m], h, w[m])
            if k < last:
                h = h.relu_()  # in place on the GEMM's output (see NNCritic.forward)
        return h.view(1, -1)

    def forward(
        self,
        x: Tensor,
        samples: int = 1,
        *,
        noise: Sequence[Tensor] | None = None,
        generator: torch.Generator | None = None,
        shared_masks: bool = False,
    ) -> Tensor:
        """Q of every member ``[M, B]`` (the summands of eqs. 8/9); ``samples`` is ignored.

        ``x`` is ``[B, in]`` (every member sees the same batch; broadcast as a stride-0
        batch dimension, no copy) or ``[M, B, in]`` (member m sees ``x[m]``).
        """
        if x.dim() == 2:
            check_input(x, self.in_dim)
            h = x.unsqueeze(0).expand(self.members, -1, -1)
        elif x.dim() == 3 and x.shape[0] == self.members and x.shape[2] == self.in_dim:
            h = x
        else:
            raise ValueError(
                f"ensemble expects x of shape [B, {self.in_dim}] or "
                f"[{self.members}, B, {self.in_dim}], got {tuple(x.shape)}"
            )
        last = len(self.weights) - 1
        for k, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            # The first and the output layer stay float32 (worker.core.precision).
            exact = k in (0, last)
            h = full_precision(torch.baddbmm, b, h, w) if exact else torch.baddbmm(b, h, w)
            if k < last:
                h = h.relu_()  # in place on the GEMM's output (see NNCritic.forward)
        return h.view(self.members, -1)
