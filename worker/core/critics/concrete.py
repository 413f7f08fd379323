"""Concrete Dropout critic (Gal, Hron, Kendall 2017): MC Dropout with learned rates."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import cast

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from worker.core.critics.base import Critic, check_input, mlp_dims
from worker.core.critics.masks import LANES, blocks, check_noise, random_lanes
from worker.core.precision import full_precision

#: Concrete Dropout's relaxation temperature (Gal, Hron, Kendall 2017 use 0.1).
CONCRETE_TEMPERATURE = 0.1


class ConcreteDropoutCritic(Critic):
    """Concrete Dropout critic (Gal, Hron, Kendall 2017): MC Dropout with learned rates.

    Each dropout layer i has a learnable logit l_i, p_i = sigmoid(l_i), initialised to
    ``p``. The Bernoulli mask is relaxed to the Concrete distribution with temperature
    t = 0.1 so that it is differentiable in p_i:

        drop = sigmoid((log p - log(1-p) + log u - log(1-u)) / t),   u ~ U(0, 1)
        x    <- x * (1 - drop) / (1 - p)

    computed in logit space as ``sigmoid(-(l + logit(u)) / t)``: no eps is needed for p, and
    u is never 0 or 1 (see :meth:`sample_noise`). The 1/(1-p) factor is applied to
    the next layer's (small) weight matrix instead of the (large) activations: same product,
    still differentiable in p. ``sample_noise`` returns the logistic noise logit(u) per layer.

    :meth:`regularisation` is the paper's KL term, summed over the dropout layers:
    ``weight_reg * ||W||^2 / (1-p) + dropout_reg * K * (p log p + (1-p) log(1-p))`` with W
    the weight matrix after the dropout (bias excluded, as in the Keras reference code) and K
    its input width. Add it to the critic loss.
    """

    stochastic = True

    def __init__(
        self,
        in_dim: int,
        hidden: int = 256,
        layers: int = 3,
        p: float = 0.1,
        n_samples: int = 10,
        weight_reg: float = 1e-6,
        dropout_reg: float = 1e-5,
        input_dropout: bool = True,
        temperature: float = CONCRETE_TEMPERATURE,
    ) -> None:
        super().__init__()
        if not 0.0 < p < 1.0:
            raise ValueError(f"dropout rate must be in (0, 1), got {p}")
        self.in_dim = in_dim
        self.n_samples = n_samples
        self.input_dropout = input_dropout
        self.weight_reg = weight_reg
        self.dropout_reg = dropout_reg
        self.temperature = temperature
        self.linears = nn.ModuleList(nn.Linear(i, o) for i, o in mlp_dims(in_dim, hidden, layers))
        # The layers that have a dropout in front of them.
        self._dropped = list(self.lins) if input_dropout else list(self.lins[1:])
        logit = math.log(p) - math.log1p(-p)
        self.p_logits = nn.Parameter(torch.full((len(self._dropped),), logit))

    @property
    def lins(self) -> Sequence[nn.Linear]:
        """The linear layers, typed (``nn.ModuleList`` is typed as holding any ``Module``)."""
        return cast("Sequence[nn.Linear]", self.linears)

    def dropout_rates(self) -> list[float]:
        return torch.sigmoid(self.p_logits.detach()).tolist()

    def sample_noise(
        self, samples: int, batch: int, generator: torch.Generator | None = None
    ) -> list[Tensor]:
        """Logistic noise logit(u), u ~ U(0,1), ``[samples, batch, units]`` per dropout layer.

        u is a 16-bit uniform lane (4 per 64-bit random word, as for MC Dropout, cheaper than
        one ``torch.rand`` float each) at the lane's midpoint,
        u = (k + 1/2) / 65536, k = 0..65535: never 0 or 1, so logit(u) is finite without the
        reference code's eps, and |logit(u)| <= 11.8.
        """
        w = self.lins[0].weight
        dims = [lin.in_features for lin in self._dropped]
        sizes = [samples * batch * d for d in dims]
        n = sum(sizes)
        lanes = random_lanes(n, w.device, generator)
        # int16 + python float promotes to float32; k + 0.5 and the division by 2**16 are exact.
        u = torch.add(lanes, LANES // 2 + 0.5).mul_(1.0 / LANES)
        noise = u.logit_() if w.dtype == u.dtype else u.logit_().to(w.dtype)
        return [n.view(samples, batch, d) for n, d in zip(noise.split(sizes), dims, strict=True)]

    def regularisation(self) -> Tensor:
        """Concrete Dropout's regulariser (the KL term of the variational objective)."""
        p = torch.sigmoid(self.p_logits)
        log_p = F.logsigmoid(self.p_logits)
        log_1mp = F.logsigmoid(-self.p_logits)
        retain = torch.sigmoid(-self.p_logits)  # 1 - p without cancellation
        sq = torch.stack([lin.weight.square().sum() for lin in self._dropped])
        dims = torch.tensor([float(lin.in_features) for lin in self._dropped], device=p.device)
        weight_term = self.weight_reg * sq / retain
        entropy_term = self.dropout_reg * dims * (p * log_p + (1.0 - p) * log_1mp)
        return (weight_term + entropy_term).sum()

    def forward(
        self,
        x: Tensor,
        samples: int = 1,
        *,
        noise: Sequence[Tensor] | None = None,
        generator: torch.Generator | None = None,
        shared_masks: bool = False,
    ) -> Tensor:
        """S relaxed-dropout passes ``[S, B]`` in one batched forward.

        ``shared_masks`` and the shapes of ``noise`` as in :meth:`MCDropoutCritic.forward`.
        """
        check_input(x, self.in_dim)
        s, b = samples, x.shape[0]
        if noise is None:
            draws = self.sample_noise(s, 1 if shared_masks else b, generator)
        else:
            draws = list(noise)
        dims = [lin.in_features for lin in self._dropped]
        check_noise(draws, s, b, dims)
        inv_t = 1.0 / self.temperature
        # keep = 1 - drop = sigmoid(-(l + logit u) / t); the constant -l/t is one scalar.
        offsets = -self.p_logits * inv_t
        inv_retain = 1.0 / torch.sigmoid(-self.p_logits)
        # Without autograd, our own fresh draws and activations can be overwritten.
        inplace = not torch.is_grad_enabled()
        own = inplace and noise is None
        it = iter(range(len(dims)))

        def keep(i: int) -> Tensor:
            if own:
                return draws[i].mul_(-inv_t).add_(offsets[i]).sigmoid_()
            return torch.sigmoid(torch.add(offsets[i], draws[i], alpha=-inv_t))

        first = self.lins[0]
        if self.input_dropout:
            i = next(it)
            xb, kb = blocks(x.unsqueeze(0).expand(s, b, -1), keep(i), s)
            h = (xb * kb).view(s * b, self.in_dim)
            z = full_precision(torch.addmm, first.bias, h, (first.weight * inv_retain[i]).t())
        else:
            z = full_precision(F.linear, x, first.weight, first.bias)
            if s > 1:
                # A copy, never a view: with b = 1 an expanded reshape has stride 0 over the
                # samples, and the in-place mask/ReLU below would write one row S times.
                z = z.repeat(s, 1)
        last = len(self.lins) - 1
        for layer, lin in enumerate(self.lins[1:], start=1):
            i = next(it)
            # relu_ on z itself, not a view of it (see masks.masked_relu). With autograd, the
            # gradient of keep needs relu(z): keep it, multiply out of place.
            hb, kb = blocks(z.relu_(), keep(i), s)
            h = (hb.mul_(kb) if inplace else hb * kb).view(s * b, -1)
            w = (lin.weight * inv_retain[i]).t()
            if layer < last:
                z = torch.addmm(lin.bias, h, w)
            else:  # Q itself stays a float32 sum (worker.core.precision)
                z = full_precision(torch.addmm, lin.bias, h, w)
        return z.view(s, b)
