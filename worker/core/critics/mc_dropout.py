"""MC Dropout critic (Gal and Ghahramani 2016; paper IV-A, eqs. 5-7).

The S passes are ONE batched forward: weights are shared across samples, so the
input ``[S, B, in]`` is flattened to ``[S*B, in]`` and every layer is a single GEMM
(``addmm``). The inverted-dropout scale 1/(1-p) is folded into the GEMM's ``alpha``
(free) instead of a pass over the activations. A mask is a 16-bit lane compared with
an integer threshold (:mod:`worker.core.critics.masks`): the effective rate is
``round(p * 65536) / 65536`` (within 1e-5 of p), and the scale uses that effective
rate so E[mask * scale] = 1 exactly.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import cast

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from worker.core.critics.base import Critic, check_input, mlp_dims
from worker.core.critics.masks import LANES, check_noise, masked_relu, random_lanes
from worker.core.precision import compute_dtype, full_precision


class MCDropoutCritic(Critic):
    """MC Dropout critic (Gal and Ghahramani 2016; paper IV-A, eqs. 5-7).

    Inverted dropout with rate p before every weight layer, active in training AND in
    inference (``eval()`` does not switch it off: the uncertainty *is* the spread of the
    stochastic passes). ``forward(x, S)`` draws independent Bernoulli masks per (sample, row,
    unit) and computes the S passes as one GEMM per layer on ``[S*B, units]``.

    ``sample_noise`` returns the keep-masks (0/1, unscaled; one ``[S, B, units]`` tensor per
    dropout layer); ``forward`` multiplies activations by them and applies 1/(1-p) through the
    next GEMM (:meth:`_scaled`).
    """

    stochastic = True

    def __init__(
        self,
        in_dim: int,
        hidden: int = 256,
        layers: int = 3,
        p: float = 0.1,
        n_samples: int = 10,
        input_dropout: bool = True,
    ) -> None:
        super().__init__()
        if not 0.0 < p < 1.0:
            raise ValueError(f"dropout rate must be in (0, 1), got {p}")
        self.in_dim = in_dim
        self.n_samples = n_samples
        self.input_dropout = input_dropout
        self.linears = nn.ModuleList(nn.Linear(i, o) for i, o in mlp_dims(in_dim, hidden, layers))
        # Integer threshold on a uniform int16 lane u in [-32768, 32767]: keep iff u >= thr,
        # so P(drop) = (thr + 32768) / 65536 = p_eff. At least one lane value on each side so
        # that 0 < p_eff < 1 for every configured rate.
        drops = min(LANES - 1, max(1, round(p * LANES)))
        self._threshold = drops - LANES // 2
        self.p = drops / LANES
        self._scale = 1.0 / (1.0 - self.p)
        # Widths of the dropped activations, one per dropout layer.
        self._mask_dims = [lin.in_features for lin in self.lins]
        if not input_dropout:
            self._mask_dims = self._mask_dims[1:]

    @property
    def lins(self) -> Sequence[nn.Linear]:
        """The linear layers, typed (``nn.ModuleList`` is typed as holding any ``Module``)."""
        return cast("Sequence[nn.Linear]", self.linears)

    def dropout_rates(self) -> list[float]:
        return [self.p] * len(self._mask_dims)

    def sample_noise(
        self, samples: int, batch: int, generator: torch.Generator | None = None
    ) -> list[Tensor]:
        """Keep-masks (float 0/1) ``[samples, batch, units]`` for each dropout layer.

        All layers' masks come from one buffer of 64-bit random words, each split into four
        16-bit lanes: one RNG call and one comparison for the whole forward.
        """
        device = self.lins[0].weight.device
        dtype = compute_dtype(self.lins[0].weight)
        sizes = [samples * batch * d for d in self._mask_dims]
        n = sum(sizes)
        lanes = random_lanes(n, device, generator)
        keep = torch.empty(n, dtype=dtype, device=device)
        torch.ge(lanes, self._threshold, out=keep)
        return [
            m.view(samples, batch, d)
            for m, d in zip(keep.split(sizes), self._mask_dims, strict=True)
        ]

    def forward(
        self,
        x: Tensor,
        samples: int = 1,
        *,
        noise: Sequence[Tensor] | None = None,
        generator: torch.Generator | None = None,
        shared_masks: bool = False,
    ) -> Tensor:
        """S stochastic passes ``[S, B]`` in one batched forward (the summands of eqs. 5/6).

        By default every (sample, row, unit) has its own mask. ``shared_masks=True`` draws
        masks per (sample, unit) only and broadcasts them over the rows: pass n is then one
        sampled network theta_n applied to the whole batch, which is eq. 5/6 read literally;
        each row's S passes have exactly the same distribution as with per-row masks, the
        rows are merely evaluated with common random numbers (which reduces the noise of
        comparing rows, e.g. candidates in argmax). It skips S*B*units random draws, a large
        share of the inference time (docs/benchmarks_critics.md).
        ``noise`` may hold either shape, ``[S, B, d]`` or ``[S, 1, d]``.
        """
        check_input(x, self.in_dim)
        s, b = samples, x.shape[0]
        if noise is None:
            masks = self.sample_noise(s, 1 if shared_masks else b, generator)
        else:
            masks = list(noise)
        check_noise(masks, s, b, self._mask_dims)
        it = iter(masks)
        first = self.lins[0]
        if self.input_dropout:
            m = next(it)  # [S, G, in]: rows in G blocks
            h = (x.view(1, m.shape[1], -1, self.in_dim) * m.unsqueeze(2)).view(s * b, -1)
            w, alpha = self._scaled(first.weight)
            z = full_precision(torch.addmm, first.bias, h, w.t(), alpha=alpha)
        else:
            # No mask on the input: x @ W1 is the same for every sample, compute it once.
            z = full_precision(F.linear, x, first.weight, first.bias)
            if s > 1:
                # A copy, never a view: with b = 1 an expanded reshape has stride 0 over the
                # samples, and the in-place mask/ReLU below would write one row S times.
                z = z.repeat(s, 1)
        last = len(self.lins) - 1
        for k, lin in enumerate(self.lins[1:], start=1):
            h = masked_relu(z, next(it), s)
            w, alpha = self._scaled(lin.weight)
            if k < last:
                z = torch.addmm(lin.bias, h, w.t(), alpha=alpha)
            else:  # Q itself stays a float32 sum (worker.core.precision)
                z = full_precision(torch.addmm, lin.bias, h, w.t(), alpha=alpha)
        return z.view(s, b)

    def _scaled(self, weight: Tensor) -> tuple[Tensor, float]:
        """The inverted-dropout scale 1/(1-p) as ``(weight, alpha)`` of the next GEMM.

        Without autograd it is the GEMM's ``alpha`` (free). With autograd, ``alpha`` costs
        a pass over each of the GEMM's input and weight gradients in the backward (bfloat16
        ``[B, units]`` multiplies), so the float32 weight is scaled instead: one
        ``[units, units]`` multiply forward and one backward, none for the input gradient.
        """
        if torch.is_grad_enabled():
            return weight * self._scale, 1.0
        return weight, self._scale
