"""SVI critic: mean-field Gaussian weights trained on the ELBO (Bayes by Backprop; paper III-B).

Blundell et al. 2015, "Weight Uncertainty in Neural Networks": every weight and bias has a
Gaussian variational posterior ``q(w) = N(mu, softplus(rho)^2)``; a sampled network is
``w = mu + softplus(rho) * eps``, ``eps ~ N(0, 1)`` (the reparameterisation trick), so the
ELBO's data term is differentiable in (mu, rho); the ELBO's other term is the closed-form
``KL(q(w) || p(w))`` to the prior ``p(w) = N(0, prior_sigma^2)``, by default
``prior_sigma = 1 / sqrt(fan_in)`` per layer (the scale of the layers' initialisation, so
that the prior's networks have outputs of the data's order; bayesian-torch's default N(0, 1)
makes a 256-wide layer's prior outputs 16 times larger, and its KL, summed over 140k
weights, then outweighs the TD error by orders of magnitude). Trained by stochastic
mini-batches, that is Stochastic Variational Inference (Hoffman et al. 2013, paper [31]):
the negative ELBO per data point is ``loss(batch) + KL / n_data``.

What ``bayesian-torch`` (Intel Labs) does here and what this module does:

* the variational layers are ``bayesian_torch.layers.LinearReparameterization``: their
  parameters ``mu_weight, rho_weight, mu_bias, rho_bias``, their initialisation and prior
  buffers, and their closed-form Gaussian KL (``kl_div``), which :meth:`SVICritic.kl` sums
  over every weight (the library averages it per tensor: :meth:`SVICritic.kl`);
* the S sampled networks of one forward are drawn here, as ``[S, out, in]`` weight tensors
  from the layers' own (mu, rho), and applied as one batched GEMM per layer (as the
  ensemble does with its members): the library's ``forward`` draws one network per call from
  torch's global generator, so S passes would be S Python-level forwards, chunks of a big
  candidate set would see different networks, and ``generator`` could not be honoured.
  ``tests/worker/core/test_svi_critic.py`` checks that a forward with the same draws equals
  the library layer's own formula.

Predictive mean and variance over S sampled networks are eqs. 5/6 (:func:`predictive`),
computed by :meth:`Critic.mean_var` / :meth:`SVICritic.mean_var` with ``cfg.mc_samples``.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import cast

import torch
import torch.nn.functional as F
from bayesian_torch.layers import LinearReparameterization
from torch import Tensor, nn

from worker.core.critics.base import MAX_ROWS, Critic, check_input, mlp_dims, predictive
from worker.core.precision import full_precision

#: Initial posterior std softplus(rho0) = 0.0486: small against the weights' scale, so the
#: sampled networks start close to their mean (Blundell et al. initialise rho the same way).
RHO_INIT = -3.0


class SVICritic(Critic):
    """Bayes-by-Backprop MLP: ``forward(x, S) -> [S, B]`` Q of S sampled networks.

    ``n_data`` is the data-set size N of the ELBO's KL weight 1/N (:meth:`regularisation`);
    :func:`worker.core.critics.make_critic` passes the run's step budget (the number of real
    transitions the replay buffer will have seen).
    """

    stochastic = True

    def __init__(
        self,
        in_dim: int,
        hidden: int = 256,
        layers: int = 3,
        n_samples: int = 10,
        n_data: int = 10_000,
        prior_sigma: float | None = None,
        rho_init: float = RHO_INIT,
    ) -> None:
        super().__init__()
        if n_data < 1:
            raise ValueError(f"n_data must be >= 1, got {n_data}")
        self.in_dim = in_dim
        self.n_samples = n_samples
        self.kl_weight = 1.0 / n_data
        # bayesian-torch calls the prior's standard deviation ``prior_variance``
        # (it fills ``prior_weight_sigma`` with it).
        self.linears = nn.ModuleList(
            LinearReparameterization(
                i,
                o,
                prior_mean=0.0,
                prior_variance=i**-0.5 if prior_sigma is None else prior_sigma,
                posterior_rho_init=rho_init,
            )
            for i, o in mlp_dims(in_dim, hidden, layers)
        )

    @property
    def lins(self) -> Sequence[LinearReparameterization]:
        """The linear layers, typed (``nn.ModuleList`` is typed as holding any ``Module``)."""
        return cast("Sequence[LinearReparameterization]", self.linears)

    def sample_noise(
        self, samples: int, batch: int = 1, generator: torch.Generator | None = None
    ) -> list[Tensor]:
        """The eps ~ N(0, 1) of S sampled networks: ``[S, out, in]`` and ``[S, out]`` per layer.

        One set of networks for all rows (``batch`` is ignored): the DDPG target pass draws
        them here with the learner's generator, so they are part of its checkpointed state.
        """
        out = []
        for lin in self.lins:
            mu_w = lin.mu_weight
            kw = {"generator": generator, "device": mu_w.device, "dtype": mu_w.dtype}
            out.append(torch.randn((samples, *mu_w.shape), **kw))
            out.append(torch.randn((samples, *lin.mu_bias.shape), **kw))
        return out

    def sample_weights(
        self,
        samples: int,
        generator: torch.Generator | None = None,
        noise: Sequence[Tensor] | None = None,
    ) -> list[tuple[Tensor, Tensor]]:
        """S sampled networks: per layer ``(W [S, in, out], b [S, 1, out])``,
        ``w = mu + softplus(rho) * eps`` (differentiable in mu and rho); ``noise`` replays
        :meth:`sample_noise`."""
        eps = list(self.sample_noise(samples, 1, generator) if noise is None else noise)
        if len(eps) != 2 * len(self.lins):
            raise ValueError(f"noise must be sample_noise(S): {2 * len(self.lins)} tensors")
        out = []
        for k, lin in enumerate(self.lins):
            w = lin.mu_weight + F.softplus(lin.rho_weight) * eps[2 * k]  # [S, out, in]
            b = lin.mu_bias + F.softplus(lin.rho_bias) * eps[2 * k + 1]  # [S, out]
            out.append((w.transpose(1, 2), b.unsqueeze(1)))
        return out

    def forward(
        self,
        x: Tensor,
        samples: int = 1,
        *,
        noise: Sequence[Tensor] | None = None,
        generator: torch.Generator | None = None,
        shared_masks: bool = False,
        weights: list[tuple[Tensor, Tensor]] | None = None,
    ) -> Tensor:
        """Q of S sampled networks ``[S, B]`` (the summands of eqs. 5/6).

        Each sampled network evaluates every row (a network per pass, as eqs. 5/6 write it,
        so ``shared_masks`` changes nothing). ``noise`` replays :meth:`sample_noise`,
        ``weights`` :meth:`sample_weights`.
        """
        check_input(x, self.in_dim)
        ws = self.sample_weights(samples, generator, noise) if weights is None else weights
        s = ws[0][0].shape[0]
        h = x.unsqueeze(0).expand(s, -1, -1)
        last = len(ws) - 1
        for k, (w, b) in enumerate(ws):
            # The first and the output layer stay float32 (worker.core.precision).
            exact = k in (0, last)
            h = full_precision(torch.baddbmm, b, h, w) if exact else torch.baddbmm(b, h, w)
            if k < last:
                h = h.relu_()
        return h.view(s, -1)

    def kl(self) -> Tensor:
        """``KL(q || p)`` summed over every weight and bias (bayesian-torch's closed form).

        The library's ``kl_div`` (and so ``kl_loss()``) returns the *mean* over a tensor's
        elements; the ELBO's KL is the sum over all weights, so each tensor's mean is
        multiplied by its number of elements.
        """
        terms = []
        for lin in self.lins:
            for mu, rho, prior_mu, prior_sigma in (
                (lin.mu_weight, lin.rho_weight, lin.prior_weight_mu, lin.prior_weight_sigma),
                (lin.mu_bias, lin.rho_bias, lin.prior_bias_mu, lin.prior_bias_sigma),
            ):
                mean = lin.kl_div(mu, F.softplus(rho), prior_mu, prior_sigma)
                terms.append(mean * mu.numel())
        return torch.stack(terms).sum()

    def regularisation(self) -> Tensor:
        """The ELBO's KL term per data point, ``KL(q || p) / N``: add it to the mean loss."""
        return self.kl() * self.kl_weight

    @torch.inference_mode()
    def mean_var(
        self,
        x: Tensor,
        samples: int | None = None,
        generator: torch.Generator | None = None,
        shared_masks: bool = False,
    ) -> tuple[Tensor, Tensor]:
        """Predictive mean and variance [B] (eqs. 5/6) over S sampled networks, no gradient.

        The S networks are drawn once and evaluate every chunk of at most ``MAX_ROWS // S``
        rows, so all rows (candidate goals, grid cells) are compared under the same networks.
        """
        s = self.n_samples if samples is None else samples
        ws = self.sample_weights(s, generator)
        rows = max(1, MAX_ROWS // max(1, s))
        means, variances = [], []
        for chunk in x.split(rows, dim=-2):
            m, v = predictive(self(chunk, weights=ws))
            means.append(m)
            variances.append(v)
        return torch.cat(means), torch.cat(variances)
