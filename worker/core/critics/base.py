"""What every critic is: ``forward(x, samples) -> Q samples [S, B]``, and the predictive moments.

:func:`predictive` turns S samples of Q into the predictive mean and variance of
eqs. 5/6 (MC Dropout, N = S passes) and eqs. 8/9 (Deep Ensemble, M = S members);
:class:`Critic` adds the no-grad inference helpers (:meth:`Critic.mean_var`,
:meth:`Critic.sigma`) that candidate scoring and grids use.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

#: Inference helpers process at most this many (sample x row) activation rows per chunk:
#: memory stays bounded for any candidate set or grid, and each activation stays in the
#: per-core L2 cache (docs/benchmarks_critics.md, design measurements).
MAX_ROWS = 2048


def mlp_dims(in_dim: int, hidden: int, layers: int) -> list[tuple[int, int]]:
    """(fan_in, fan_out) of each weight layer: ``layers`` hidden layers, then a scalar output."""
    return [(in_dim, hidden)] + [(hidden, hidden)] * (layers - 1) + [(hidden, 1)]


def predictive(q: Tensor) -> tuple[Tensor, Tensor]:
    """Predictive mean and variance of Q from its samples (eqs. 5/6 and 8/9).

    ``q`` is ``[S, B]`` (S passes or members). The mean is eq. 5 / 8,
    ``E[Q] = 1/S sum_s Q_s``. The variance is eq. 6 / 9, the *population* variance
    ``1/S sum_s Q_s^2 - E[Q]^2`` (divisor S, not S-1), computed as the mean of squared
    deviations ``1/S sum_s (Q_s - E[Q])^2``: algebraically identical, but never negative and
    free of the catastrophic cancellation of the raw-moment form when |E[Q]| >> sigma (Q of
    these tasks is around -1/(1-gamma) = -50, sigma is often 1e-2). Differentiable; for a
    gradient through ``sigma = sqrt(var)`` (eq. 11) use ``sqrt(var + eps)``, since the
    derivative of sqrt is infinite at 0. S = 1 gives variance 0.
    """
    if q.dim() != 2:
        raise ValueError(f"predictive expects Q samples of shape [S, B], got {tuple(q.shape)}")
    mean = q.mean(dim=0)
    var = (q - mean).square().mean(dim=0)
    return mean, var


def check_input(x: Tensor, in_dim: int) -> None:
    if x.dim() != 2 or x.shape[1] != in_dim:
        raise ValueError(f"critic expects x of shape [B, {in_dim}], got {tuple(x.shape)}")


class Critic(nn.Module):
    """Base class: ``forward(x, samples) -> Q samples [S, B]`` plus the Bayesian extras."""

    #: S of the uncertainty helpers: 1 for nn, M for the ensemble, mc_samples for dropout.
    n_samples: int
    #: Input width (obs + goal + action).
    in_dim: int
    #: Whether two calls on the same input can differ (dropout critics).
    stochastic: bool = False

    def forward(  # pragma: no cover - abstract
        self,
        x: Tensor,
        samples: int = 1,
        *,
        noise: Sequence[Tensor] | None = None,
        generator: torch.Generator | None = None,
        shared_masks: bool = False,
    ) -> Tensor:
        raise NotImplementedError

    def sample_noise(
        self, samples: int, batch: int, generator: torch.Generator | None = None
    ) -> list[Tensor] | None:
        """The random draws of one batched forward (one tensor per dropout layer), or None."""
        return None

    def dropout_rates(self) -> list[float] | None:
        """Dropout rate of each dropout layer (input layer first), None without dropout."""
        return None

    def regularisation(self) -> Tensor:
        """Term to add to the critic loss: Concrete Dropout's regulariser, 0 otherwise."""
        return next(self.parameters()).new_zeros(())

    @torch.inference_mode()
    def mean_var(
        self,
        x: Tensor,
        samples: int | None = None,
        generator: torch.Generator | None = None,
        shared_masks: bool = False,
    ) -> tuple[Tensor, Tensor]:
        """Predictive mean and variance [B] (eqs. 5/6 or 8/9), no gradient.

        ``samples`` defaults to :attr:`n_samples`. Rows are processed in chunks of at most
        ``MAX_ROWS // S`` (bounded memory for 100k candidates x 100 passes, activations in
        cache; see ``MAX_ROWS``); with
        per-row masks the chunks' masks are independent like the rows' masks within a chunk;
        with ``shared_masks`` every chunk uses the same S sampled networks.
        """
        s = self.n_samples if samples is None else samples
        b = x.shape[-2]
        rows = max(1, MAX_ROWS // max(1, s))
        if b <= rows:
            return predictive(self(x, s, generator=generator, shared_masks=shared_masks))
        chunks = -(-b // rows)
        rows = -(-b // chunks)  # equal chunks: 1000 rows -> 5 x 200, not 4 x 204 + 184
        noise = self.sample_noise(s, 1, generator) if shared_masks else None
        means, variances = [], []
        for chunk in x.split(rows, dim=-2):
            m, v = predictive(self(chunk, s, noise=noise, generator=generator))
            means.append(m)
            variances.append(v)
        return torch.cat(means), torch.cat(variances)

    def sigma(
        self,
        x: Tensor,
        samples: int | None = None,
        generator: torch.Generator | None = None,
        shared_masks: bool = False,
    ) -> Tensor:
        """Predictive standard deviation [B] for candidate scoring and grids (no gradient).

        Dropout critics use ``samples`` (default ``cfg.mc_samples``) passes, the ensemble its
        M members, the nn critic returns zeros. ``shared_masks``: see
        :meth:`MCDropoutCritic.forward`.
        """
        return self.mean_var(x, samples, generator, shared_masks)[1].sqrt()
