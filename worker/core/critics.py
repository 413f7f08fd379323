"""The critics Q(s, g, a): a plain MLP and three Bayesian approximations (paper III-B, IV-A).

Every critic maps an input batch ``x`` of shape ``[B, in]`` (normalised observation, goal and
action, concatenated) to *samples* of Q of shape ``[S, B]``; :func:`predictive` turns the
samples into the predictive mean and variance of eqs. 5/6 (MC Dropout, N = S passes) and
eqs. 8/9 (Deep Ensemble, M = S members).

======================  ==========================================================  ========
``cfg.critic``          what a sample is                                            S
======================  ==========================================================  ========
``nn``                  the deterministic MLP                                       1
``mc_dropout``          one stochastic pass, fixed rate ``cfg.dropout`` (Gal 2016)   ``samples``
``ensemble``            one of M independently initialised MLPs (Lakshminarayanan)  M
``concrete_dropout``    one pass with learned rates (Gal, Hron, Kendall 2017)       ``samples``
======================  ==========================================================  ========

Architecture: ``cfg.layers`` hidden layers of ``cfg.hidden`` ReLU units and a linear scalar
output. The dropout critics apply dropout *before every weight layer*, the input layer
included ("dropout applied before every layer", paper IV-A; Gal's construction that makes
the network a GP approximation needs a mask on each weight matrix's input). Pass
``input_dropout=False`` to the classes to exclude the input layer (then the first matmul is
shared across the S samples). :func:`make_critic` follows ``cfg.input_dropout``, off by
default: masking the critic's normalised goal coordinates cost reach its precision (test
success 0.50-0.75 after 5,000 steps with input dropout, 1.0 without; docs/benchmarks.md).

The interface (``docs/architecture.md``), with these refinements:

* ``forward(x, samples=1, *, noise=None, generator=None) -> [S, B]``. ``noise`` takes
  explicit random draws from :meth:`Critic.sample_noise` (keep-masks for ``mc_dropout``,
  logistic noise for ``concrete_dropout``) so that a test can replay exactly the same masks in
  an explicit loop; ``generator`` is a ``torch.Generator`` for the draws. Both are ignored by
  the deterministic critics.
* ``nn`` always returns ``[1, B]`` whatever ``samples`` says (repeating a deterministic pass
  is pointless); ``ensemble`` always returns ``[M, B]`` and also accepts ``x`` of shape
  ``[M, B, in]``: member m gets its own batch ``x[m]`` (the paper trains each member on its
  own shuffled batch). To train the members *independently*, sum the members' losses
  (``((q - y) ** 2).mean(1).sum()``), so each member's gradient is that of its own loss.
* ``noise`` draws may be ``[S, G, d]`` for any G dividing B: the rows form G consecutive
  blocks and block j is evaluated by the S sampled networks ``noise[:, j]`` (G = B: per-row
  masks; G = 1: one set for all rows). The DDPG target pass uses one block per update.
* ``forward(..., shared_masks=True)`` (dropout critics, opt-in): masks per (sample, unit),
  shared by all rows, i.e. N sampled networks theta_n as eqs. 5/6 write it. Each row's
  predictive mean/variance has the same distribution as with the default per-(sample, row,
  unit) masks; rows are evaluated with common random numbers. Much cheaper inference
  (no S*B*units random draws); meant for candidate scoring and grids, not for training.
* ``mean_var(x, samples=None, generator=None, shared_masks=False)`` and ``sigma(...)``:
  no-grad inference helpers (``torch.inference_mode``) with ``cfg.mc_samples`` passes by
  default, chunked so that huge candidate sets or grids never build more than ``MAX_ROWS``
  activation rows at once.
* ``sample_noise(samples, batch, generator=None)``: the random draws of one forward.

Precision: inference is always float32. bfloat16 GEMMs (AMX) are ~4.5x faster here at
256x256x256, but the predictive spread is a small difference of large values: run wholly in
bfloat16 (Q itself rounded) with Q ~ -20 and sigma ~ 0.03, sigma was off by ~45% (median);
with float32 first and output layers by 0.1% (median, trained reach critic at Q ~ -2), an
error that grows with |Q| / sigma. Training may use bfloat16 for the hidden layers
(``cfg.learner_precision``, :mod:`worker.core.precision`): every forward runs its first and output
layer through :func:`worker.core.precision.full_precision`, so Q stays a float32 sum.
``torch.compile`` took ~37 s to compile one dropout layer and its Inductor RNG was slower than
eager (compiling the whole bf16 update: 20 s, then 12.9 ms per update against 8.0 ms). Use
``Adam(fused=True)`` for the critic: the default for-loop Adam step is ~6 ms of the ensemble's
update (1 ms fused).

Performance (see ``bench/bench_critics.py`` and ``docs/benchmarks_critics.md``): the S passes
of a dropout critic are ONE batched forward. Weights are shared across samples, so the input
``[S, B, in]`` is flattened to ``[S*B, in]`` and every layer is a single GEMM (``addmm``);
the inverted-dropout scale 1/(1-p) is folded into the GEMM's ``alpha`` (free) instead of a
pass over the activations. On this CPU drawing the masks costs as much as the GEMMs when
drawn with ``torch.rand`` (mt19937, one float per mask), so a mask is one uniform *16-bit*
lane of a 64-bit random word (4 masks per draw) compared with an integer threshold: the
effective rate is ``round(p * 65536) / 65536`` (within 1e-5 of p), and the scale uses that
effective rate so E[mask * scale] = 1 exactly (with autograd the scale multiplies the
float32 weight instead, which spares the backward a pass over each gradient). The
ensemble keeps its weights batched as ``[M, in, out]`` and runs ``baddbmm``: one kernel per
layer for all members, and one Adam tensor per layer instead of M.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from worker.core.precision import compute_dtype, full_precision

if TYPE_CHECKING:
    from worker.contract.config import TrainConfig

__all__ = [
    "MAX_ROWS",
    "ConcreteDropoutCritic",
    "Critic",
    "EnsembleCritic",
    "MCDropoutCritic",
    "NNCritic",
    "make_critic",
    "mlp_dims",
    "predictive",
]

#: Inference helpers process at most this many (sample x row) activation rows per chunk.
#: Memory stays bounded for any candidate set or grid, and 2048 rows x 256 units x 4 bytes
#: = 2 MB per activation stays in this CPU's per-core L2: scoring 1000 candidates x 10
#: passes in 5 chunks measured 20-30% faster than one 10000-row forward.
MAX_ROWS = 2048

#: Resolution of a dropout mask's uniform draw (16-bit lanes, see the module docstring).
_LANES = 65536

#: Concrete Dropout's relaxation temperature (Gal, Hron, Kendall 2017 use 0.1).
CONCRETE_TEMPERATURE = 0.1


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


def _check_noise(noise: Sequence[Tensor], s: int, b: int, dims: Sequence[int]) -> None:
    """Each draw must be ``[S, G, d]`` with G dividing B: per row (G = B), shared by all rows
    (G = 1) or by each of G consecutive blocks of B / G rows, all draws with the same G."""
    ok = (
        len(noise) == len(dims)
        and len({n.shape[1] for n in noise}) == 1
        and all(
            n.dim() == 3 and n.shape[0] == s and b % n.shape[1] == 0 and n.shape[2] == d
            for n, d in zip(noise, dims, strict=True)
        )
    )
    if not ok:
        raise ValueError(
            f"noise must be sample_noise({s}, G) with G dividing {b} (per row: G = {b}): "
            f"expected widths {list(dims)}, got {[tuple(n.shape) for n in noise]}"
        )


def _blocks(z: Tensor, noise: Tensor, s: int) -> tuple[Tensor, Tensor]:
    """``z`` ``[S*B, d]`` and a draw ``[S, G, d]`` as broadcastable ``[S, G, B/G, d]`` views."""
    g, d = noise.shape[1], noise.shape[2]
    return z.view(s, g, -1, d), noise.view(s, g, 1, d)


def _masked_relu(z: Tensor, mask: Tensor, s: int) -> Tensor:
    """``relu(z * m)`` for a GEMM's fresh output ``z`` ``[S*B, d]`` and 0/1 masks ``[S, G, d]``.

    ``relu(z) * m == relu(z * m)`` for 0/1 masks, and both run in place on ``z``, which
    the GEMM's backward does not need (``mul_`` by a mask saves only the mask). With
    autograd recording, an in-place op on a *view* of ``z`` would make the backward copy the
    gradient through a ``CopySlices`` node (one [S*B, d] copy per layer), so the mask is
    reshaped to ``z``'s own 2-D shape where it can be (per-row masks, or one network) and
    multiplied out of place otherwise.
    """
    g, d = mask.shape[1], mask.shape[2]
    if g * s == z.shape[0] or (s == 1 and g == 1):
        return z.mul_(mask.view(-1, d)).relu_()
    zb, mb = _blocks(z, mask, s)
    if torch.is_grad_enabled():
        return torch.mul(zb, mb).relu_().view(z.shape)
    return zb.mul_(mb).relu_().view(z.shape)


def _check_input(x: Tensor, in_dim: int) -> None:
    if x.dim() != 2 or x.shape[1] != in_dim:
        raise ValueError(f"critic expects x of shape [B, {in_dim}], got {tuple(x.shape)}")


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
        _check_input(x, self.in_dim)
        first, *hidden, out = self.linears
        # ReLU in place on each GEMM's fresh output (a GEMM's backward needs its inputs, not
        # its output): one activation buffer less per layer, ~20% of a bf16 DDPG update.
        h = full_precision(F.linear, x, first.weight, first.bias).relu_()
        for lin in hidden:
            h = lin(h).relu_()
        return full_precision(F.linear, h, out.weight, out.bias).view(1, -1)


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
        drops = min(_LANES - 1, max(1, round(p * _LANES)))
        self._threshold = drops - _LANES // 2
        self.p = drops / _LANES
        self._scale = 1.0 / (1.0 - self.p)
        # Widths of the dropped activations, one per dropout layer.
        self._mask_dims = [lin.in_features for lin in self.linears]
        if not input_dropout:
            self._mask_dims = self._mask_dims[1:]

    def dropout_rates(self) -> list[float]:
        return [self.p] * len(self._mask_dims)

    def sample_noise(
        self, samples: int, batch: int, generator: torch.Generator | None = None
    ) -> list[Tensor]:
        """Keep-masks (float 0/1) ``[samples, batch, units]`` for each dropout layer.

        All layers' masks come from one buffer of 64-bit random words, each split into four
        16-bit lanes: one RNG call and one comparison for the whole forward.
        """
        device = self.linears[0].weight.device
        dtype = compute_dtype(self.linears[0].weight)
        sizes = [samples * batch * d for d in self._mask_dims]
        n = sum(sizes)
        words = torch.empty((n + 3) // 4, dtype=torch.int64, device=device)
        # from=-2**63, to=None: the full 64-bit range, so all four lanes are uniform.
        words.random_(-(2**63), None, generator=generator)
        lanes = words.view(torch.int16)[:n]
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
        comparing rows, e.g. candidates in argmax). It skips S*B*units random draws (about a
        third of the inference time at S=10, B=256; see docs/benchmarks_critics.md).
        ``noise`` may hold either shape, ``[S, B, d]`` or ``[S, 1, d]``.
        """
        _check_input(x, self.in_dim)
        s, b = samples, x.shape[0]
        if noise is None:
            masks = self.sample_noise(s, 1 if shared_masks else b, generator)
        else:
            masks = list(noise)
        _check_noise(masks, s, b, self._mask_dims)
        it = iter(masks)
        first = self.linears[0]
        if self.input_dropout:
            m = next(it)  # [S, G, in]: rows in G blocks
            h = (x.view(1, m.shape[1], -1, self.in_dim) * m.unsqueeze(2)).view(s * b, -1)
            w, alpha = self._scaled(first.weight)
            z = full_precision(torch.addmm, first.bias, h, w.t(), alpha=alpha)
        else:
            # No mask on the input: x @ W1 is the same for every sample, compute it once.
            z = full_precision(F.linear, x, first.weight, first.bias)
            if s > 1:
                z = z.unsqueeze(0).expand(s, b, -1).reshape(s * b, -1)
        last = len(self.linears) - 1
        for k, lin in enumerate(self.linears[1:], start=1):
            h = _masked_relu(z, next(it), s)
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
        self._dropped = list(self.linears) if input_dropout else list(self.linears[1:])
        logit = math.log(p) - math.log1p(-p)
        self.p_logits = nn.Parameter(torch.full((len(self._dropped),), logit))

    def dropout_rates(self) -> list[float]:
        return torch.sigmoid(self.p_logits.detach()).tolist()

    def sample_noise(
        self, samples: int, batch: int, generator: torch.Generator | None = None
    ) -> list[Tensor]:
        """Logistic noise logit(u), u ~ U(0,1), ``[samples, batch, units]`` per dropout layer.

        u is a 16-bit uniform lane (4 per 64-bit random word, as for MC Dropout; ``torch.rand``
        costs one mt19937 draw per float and is ~4x slower here) at the lane's midpoint,
        u = (k + 1/2) / 65536, k = 0..65535: never 0 or 1, so logit(u) is finite without the
        reference code's eps, and |logit(u)| <= 11.8.
        """
        w = self.linears[0].weight
        dims = [lin.in_features for lin in self._dropped]
        sizes = [samples * batch * d for d in dims]
        n = sum(sizes)
        words = torch.empty((n + 3) // 4, dtype=torch.int64, device=w.device)
        words.random_(-(2**63), None, generator=generator)
        lanes = words.view(torch.int16)[:n]
        # int16 + python float promotes to float32; k + 0.5 and the division by 2**16 are exact.
        u = torch.add(lanes, _LANES // 2 + 0.5).mul_(1.0 / _LANES)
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
        _check_input(x, self.in_dim)
        s, b = samples, x.shape[0]
        if noise is None:
            draws = self.sample_noise(s, 1 if shared_masks else b, generator)
        else:
            draws = list(noise)
        dims = [lin.in_features for lin in self._dropped]
        _check_noise(draws, s, b, dims)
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

        first = self.linears[0]
        if self.input_dropout:
            i = next(it)
            xb, kb = _blocks(x.unsqueeze(0).expand(s, b, -1), keep(i), s)
            h = (xb * kb).view(s * b, self.in_dim)
            z = full_precision(torch.addmm, first.bias, h, (first.weight * inv_retain[i]).t())
        else:
            z = full_precision(F.linear, x, first.weight, first.bias)
            if s > 1:
                z = z.unsqueeze(0).expand(s, b, -1).reshape(s * b, -1)
        last = len(self.linears) - 1
        for layer, lin in enumerate(self.linears[1:], start=1):
            i = next(it)
            # relu_ on z itself, not a view of it (see _masked_relu). With autograd, the
            # gradient of keep needs relu(z): keep it, multiply out of place.
            hb, kb = _blocks(z.relu_(), keep(i), s)
            h = (hb.mul_(kb) if inplace else hb * kb).view(s * b, -1)
            w = (lin.weight * inv_retain[i]).t()
            if layer < last:
                z = torch.addmm(lin.bias, h, w)
            else:  # Q itself stays a float32 sum (worker.core.precision)
                z = full_precision(torch.addmm, lin.bias, h, w)
        return z.view(s, b)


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
        _check_input(x, self.in_dim)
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
            _check_input(x, self.in_dim)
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


def make_critic(cfg: TrainConfig, in_dim: int) -> Critic:
    """The critic ``cfg.critic`` for inputs of width ``in_dim`` (obs + goal + action)."""
    if cfg.critic == "nn":
        return NNCritic(in_dim, cfg.hidden, cfg.layers)
    if cfg.critic == "mc_dropout":
        return MCDropoutCritic(
            in_dim,
            cfg.hidden,
            cfg.layers,
            cfg.dropout,
            cfg.mc_samples,
            input_dropout=cfg.input_dropout,
        )
    if cfg.critic == "ensemble":
        return EnsembleCritic(in_dim, cfg.hidden, cfg.layers, cfg.ensemble_size)
    if cfg.critic == "concrete_dropout":
        return ConcreteDropoutCritic(
            in_dim,
            cfg.hidden,
            cfg.layers,
            cfg.dropout,
            cfg.mc_samples,
            weight_reg=cfg.concrete_weight_reg,
            dropout_reg=cfg.concrete_dropout_reg,
            input_dropout=cfg.input_dropout,
        )
    raise ValueError(f"unknown critic {cfg.critic!r}")
