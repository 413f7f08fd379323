"""Tests of worker/core/critics/ and worker/core/actor.py: the batched forwards against explicit
reference computations (loops of single passes, separate nn.Sequential members, numpy)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torch import nn

from worker.contract.config import TrainConfig
from worker.core.critics import (
    MAX_ROWS,
    ConcreteDropoutCritic,
    EnsembleCritic,
    MCDropoutCritic,
    NNCritic,
    make_critic,
    predictive,
)
from worker.core.critics import base as critics_base

IN, H, L = 17, 32, 3


@pytest.fixture(autouse=True)
def _seed() -> None:
    torch.manual_seed(0)


def gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def tol(dtype: torch.dtype) -> dict[str, float]:
    return (
        {"rtol": 1e-10, "atol": 1e-12} if dtype == torch.float64 else {"rtol": 1e-5, "atol": 1e-6}
    )


# --------------------------------------------------------------------------- references


def ref_mc_pass(c: MCDropoutCritic, x: torch.Tensor, masks: list[torch.Tensor]) -> torch.Tensor:
    """One textbook inverted-dropout pass: x <- x * m / (1 - p) before every Linear."""
    it = iter(masks)
    h = x
    for k, lin in enumerate(c.linears):
        if k > 0:
            h = torch.relu(h)
        if k > 0 or c.input_dropout:
            h = h * next(it) / (1.0 - c.p)
        h = h @ lin.weight.T + lin.bias
    return h.squeeze(-1)


def ref_concrete_pass(
    c: ConcreteDropoutCritic, x: torch.Tensor, noise: list[torch.Tensor]
) -> torch.Tensor:
    """One pass with Gal's concrete mask formula written with logs (and his eps)."""
    eps, t = 1e-7, c.temperature
    h = x
    for k, lin in enumerate(c.linears):
        if k > 0:
            h = torch.relu(h)
        p = torch.sigmoid(c.p_logits[k])
        u = torch.sigmoid(noise[k])  # noise is logit(u)
        drop = torch.sigmoid(
            (
                torch.log(p + eps)
                - torch.log(1 - p + eps)
                + torch.log(u + eps)
                - torch.log(1 - u + eps)
            )
            / t
        )
        h = h * (1 - drop) / (1 - p)
        h = h @ lin.weight.T + lin.bias
    return h.squeeze(-1)


def seq_mlp(in_dim: int, hidden: int, layers: int) -> nn.Sequential:
    mods: list[nn.Module] = [nn.Linear(in_dim, hidden), nn.ReLU()]
    for _ in range(layers - 1):
        mods += [nn.Linear(hidden, hidden), nn.ReLU()]
    mods.append(nn.Linear(hidden, 1))
    return nn.Sequential(*mods)


# --------------------------------------------------------------------------- predictive


def test_predictive_matches_numpy_eqs_5_6() -> None:
    rng = np.random.default_rng(1)
    q = rng.normal(-3.0, 2.0, size=(10, 64))
    mean, var = predictive(torch.from_numpy(q))
    ref_mean = q.sum(axis=0) / q.shape[0]  # eq. 5
    ref_var = (q * q).sum(axis=0) / q.shape[0] - ref_mean * ref_mean  # eq. 6, literally
    np.testing.assert_allclose(mean.numpy(), ref_mean, rtol=1e-12)
    np.testing.assert_allclose(var.numpy(), ref_var, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(var.numpy(), q.var(axis=0, ddof=0), rtol=1e-12)  # 1/N, not 1/(N-1)


def test_predictive_single_sample_and_stability() -> None:
    mean, var = predictive(torch.tensor([[1.0, -2.0, 3.0]]))
    assert torch.equal(mean, torch.tensor([1.0, -2.0, 3.0]))
    assert torch.equal(var, torch.zeros(3))
    # Q near -50 with a tiny spread: the raw-moment form cancels catastrophically in
    # float32; the implementation must stay >= 0 and close to the float64 truth.
    rng = np.random.default_rng(2)
    q64 = -50.0 + 1e-3 * rng.standard_normal((10, 1000))
    _, var = predictive(torch.from_numpy(q64).float())
    assert (var >= 0).all()
    np.testing.assert_allclose(var.numpy(), q64.var(axis=0), rtol=0.05)
    with pytest.raises(ValueError):
        predictive(torch.zeros(3))


# --------------------------------------------------------------------------- nn


def test_nn_returns_one_deterministic_sample() -> None:
    c = NNCritic(IN, H, L)
    x = torch.randn(8, IN)
    q = c(x, samples=7)
    assert q.shape == (1, 8)
    assert torch.equal(q, c(x))
    seq = nn.Sequential(*[m for lin in c.linears for m in (lin, nn.ReLU())][:-1])
    torch.testing.assert_close(q[0], seq(x).squeeze(-1))
    assert torch.equal(c.sigma(x), torch.zeros(8))
    assert c.n_samples == 1 and c.dropout_rates() is None
    assert float(c.regularisation()) == 0.0


# --------------------------------------------------------------------------- MC dropout


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("input_dropout", [True, False])
def test_mc_batched_equals_loop_of_single_passes(dtype: torch.dtype, input_dropout: bool) -> None:
    s, b = 10, 33
    c = MCDropoutCritic(IN, H, L, p=0.2, input_dropout=input_dropout).to(dtype)
    x = torch.randn(b, IN, dtype=dtype)
    masks = c.sample_noise(s, b, generator=gen(3))
    assert len(masks) == L + int(input_dropout)
    q = c(x, s, noise=masks)
    assert q.shape == (s, b) and q.dtype == dtype
    loop = torch.stack([c(x, 1, noise=[m[i : i + 1] for m in masks])[0] for i in range(s)])
    ref = torch.stack([ref_mc_pass(c, x, [m[i] for m in masks]) for i in range(s)])
    torch.testing.assert_close(q, loop, **tol(dtype))
    torch.testing.assert_close(q, ref, **tol(dtype))
    mean, var = predictive(q)
    r = ref.detach().numpy()
    np.testing.assert_allclose(mean.detach().numpy(), r.mean(0), **tol(dtype))
    np.testing.assert_allclose(var.detach().numpy(), r.var(0), rtol=1e-4, atol=1e-9)
    with torch.inference_mode():  # the in-place inference path gives the same numbers
        torch.testing.assert_close(c(x, s, noise=masks), ref.detach(), **tol(dtype))


def test_mc_default_draws_are_sample_noise() -> None:
    c = MCDropoutCritic(IN, H, L, p=0.3)
    x = torch.randn(16, IN)
    q = c(x, 5, generator=gen(7))
    assert torch.equal(q, c(x, 5, noise=c.sample_noise(5, 16, generator=gen(7))))
    assert not torch.equal(q, c(x, 5, generator=gen(8)))


def test_mc_masks_bernoulli_independent_and_rate() -> None:
    p = 0.1
    c = MCDropoutCritic(IN, H, L, p=p)
    assert abs(c.p - p) < 1e-4 and c.dropout_rates() == [c.p] * (L + 1)
    masks = c.sample_noise(40, 200, generator=gen(0))
    assert [tuple(m.shape) for m in masks] == [(40, 200, IN)] + [(40, 200, H)] * L
    flat = torch.cat([m.reshape(-1) for m in masks])
    assert set(flat.unique().tolist()) == {0.0, 1.0}
    dropped = 1.0 - flat
    se = math.sqrt(p * (1 - p) / flat.numel())
    assert abs(dropped.mean().item() - c.p) < 5 * se
    # Neighbouring lanes come from the same 64-bit word: they must still be independent.
    for lag in (1, 2, 3, 4):
        both = (dropped[:-lag] * dropped[lag:]).mean().item()
        assert abs(both - c.p**2) < 5 * math.sqrt(c.p**2 / flat.numel()) + 1e-4
    # Masks differ across samples and rows.
    m = masks[1]
    assert not torch.equal(m[0], m[1]) and not torch.equal(m[:, 0], m[:, 1])


def test_mc_dropout_is_active_in_eval_and_gives_variance() -> None:
    c = MCDropoutCritic(IN, H, L, p=0.2, n_samples=10).eval()
    x = torch.randn(50, IN)
    with torch.no_grad():
        assert not torch.equal(c(x, 3), c(x, 3))
    sigma = c.sigma(x)
    assert sigma.shape == (50,) and (sigma > 0).all()
    _, var = c.mean_var(x, samples=1)
    assert torch.equal(var, torch.zeros(50))
    # The inference helpers draw from the given generator (reproducible goal scoring).
    assert torch.equal(c.sigma(x, generator=gen(4)), c.sigma(x, generator=gen(4)))
    # Same draws as a forward with autograd (which scales the weights instead of the GEMM's
    # alpha: equal up to rounding).
    torch.testing.assert_close(
        c.sigma(x, 10, gen(4)), predictive(c(x, 10, generator=gen(4)))[1].sqrt().detach()
    )


def test_mc_inverted_scaling_keeps_the_mean() -> None:
    # A linear critic (1 layer, no ReLU in the way of the output): E over masks of the
    # output equals the dropout-free output only with the 1/(1-p) scale.
    c = MCDropoutCritic(4, 8, 1, p=0.5).double()
    x = torch.randn(3, 4, dtype=torch.float64)
    with torch.no_grad():
        c.linears[0].weight.abs_()
        c.linears[0].bias.fill_(0.1)  # keep every hidden unit positive: ReLU is identity
        x = x.abs()
        mean = c(x, 200_000).mean(0)
        no_dropout = c.linears[1](torch.relu(c.linears[0](x))).squeeze(-1)
    torch.testing.assert_close(mean, no_dropout, rtol=0.01, atol=0.01)


@pytest.mark.parametrize("cls", [MCDropoutCritic, ConcreteDropoutCritic])
def test_shared_masks_are_per_row_masks_broadcast(
    cls: type, monkeypatch: pytest.MonkeyPatch
) -> None:
    s, b = 8, 12
    c = cls(IN, H, L, p=0.2).double()
    x = torch.randn(b, IN, dtype=torch.float64)
    x[5] = x[2]  # two identical rows
    shared = c.sample_noise(s, 1, generator=gen(9))
    q = c(x, s, noise=shared)
    expanded = [m.expand(s, b, m.shape[2]).contiguous() for m in shared]
    torch.testing.assert_close(q, c(x, s, noise=expanded), rtol=1e-12, atol=1e-12)
    assert torch.equal(q, c(x, s, generator=gen(9), shared_masks=True))
    # Same network theta_n for every row: identical rows agree to rounding (a BLAS may sum
    # rows in different register blocks in another order, so not bit for bit on every CPU).
    torch.testing.assert_close(q[:, 5], q[:, 2], rtol=1e-12, atol=1e-12)
    assert not torch.allclose(q[:, 0], q[:, 1])
    per_row = c(x, s, generator=gen(9))
    assert not torch.allclose(per_row[:, 5], per_row[:, 2], rtol=1e-6, atol=1e-6)
    # Chunked inference keeps the same S networks across chunks.
    monkeypatch.setattr(critics_base, "MAX_ROWS", s * 3)
    _, var = c.mean_var(x, s, gen(1), shared_masks=True)
    torch.testing.assert_close(var[5], var[2], rtol=1e-10, atol=1e-12)
    assert (var > 0).all()


def _grads(c: torch.nn.Module, q: torch.Tensor) -> list[torch.Tensor]:
    """Parameter gradients of ``sum(q * w)`` for fixed weights w (not just of a sum)."""
    c.zero_grad()
    w = torch.linspace(-1.0, 2.0, q.numel(), dtype=q.dtype).view(q.shape)
    (q * w).sum().backward()
    return [p.grad.clone() for p in c.parameters() if p.grad is not None]


@pytest.mark.slow
@pytest.mark.parametrize("cls", [MCDropoutCritic, ConcreteDropoutCritic])
@pytest.mark.parametrize("s", [1, 3])
@pytest.mark.parametrize("input_dropout", [True, False])
def test_block_masks_are_one_network_per_block_with_gradients(
    cls: type, s: int, input_dropout: bool
) -> None:
    """Noise ``[S, G, d]``: block j of B / G consecutive rows sees the networks noise[:, j]."""
    g, rows = 4, 5
    c = cls(IN, H, L, p=0.3, input_dropout=input_dropout).double()
    x = torch.randn(g * rows, IN, dtype=torch.float64)
    noise = c.sample_noise(s, g, generator=gen(4))
    q = c(x, s, noise=noise)
    blocks = [
        c(x[j * rows : (j + 1) * rows], s, noise=[n[:, j : j + 1] for n in noise]) for j in range(g)
    ]
    torch.testing.assert_close(q, torch.cat(blocks, 1), rtol=1e-12, atol=1e-12)
    got = _grads(c, c(x, s, noise=noise))
    ref = _grads(c, torch.cat(blocks, 1))
    for a, b in zip(got, ref, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12)
    with torch.no_grad():  # the in-place no-grad path gives the same numbers
        torch.testing.assert_close(c(x, s, noise=noise), q.detach(), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("s", [1, 4])
@pytest.mark.parametrize("shared", [True, False])
def test_mc_gradients_equal_the_textbook_pass(s: int, shared: bool) -> None:
    """The in-place masked ReLUs and the scale folded into the weights: same gradients as
    ``x * m / (1 - p)`` written out, per-row and shared masks, one and several passes."""
    b = 9
    c = MCDropoutCritic(IN, H, L, p=0.25, input_dropout=False).double()
    x = torch.randn(b, IN, dtype=torch.float64)
    masks = c.sample_noise(s, 1 if shared else b, generator=gen(6))
    got = _grads(c, c(x, s, noise=masks))
    full = [m.expand(s, b, m.shape[2]) for m in masks]
    ref = _grads(c, torch.stack([ref_mc_pass(c, x, [m[i] for m in full]) for i in range(s)]))
    for a, r in zip(got, ref, strict=True):
        torch.testing.assert_close(a, r, rtol=1e-10, atol=1e-12)


def test_mc_noise_shape_is_checked() -> None:
    c = MCDropoutCritic(IN, H, L)
    with pytest.raises(ValueError):
        c(torch.randn(4, IN), 2, noise=c.sample_noise(3, 4))
    with pytest.raises(ValueError, match="dividing 4"):
        c(torch.randn(4, IN), 2, noise=c.sample_noise(2, 3))
    with pytest.raises(ValueError):
        c(torch.randn(4, IN + 1))


def test_mc_gradients_flow_to_all_layers() -> None:
    c = MCDropoutCritic(IN, H, L, p=0.2)
    predictive(c(torch.randn(32, IN), 4))[1].sum().backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in c.parameters())


# --------------------------------------------------------------------------- ensemble


@pytest.mark.slow
def test_ensemble_members_initialised_independently_like_linear() -> None:
    ens = EnsembleCritic(IN, 256, L, members=5)
    for w, b in zip(ens.weights, ens.biases, strict=True):
        bound = 1 / math.sqrt(w.shape[1])
        assert w.abs().max() <= bound and b.abs().max() <= bound
        assert abs(w.std().item() - bound / math.sqrt(3)) < 0.05 * bound  # U(-b, b)
        for i in range(5):
            for j in range(i):
                assert not torch.allclose(w[i], w[j])
        # Pairwise correlation of members' weights is ~0: independent draws.
        flat = w.detach().reshape(5, -1)
        corr = torch.corrcoef(flat)
        assert (corr - torch.eye(5)).abs().max() < 5 / math.sqrt(flat.shape[1])
    ref = nn.Linear(IN, 256)  # nn.Linear's law for comparison
    assert abs(ref.weight.std().item() - ens.weights[0].std().item()) < 0.02 / math.sqrt(IN)
    x = torch.randn(20, IN)
    q = ens(x)
    assert q.shape == (5, 20)
    assert (ens.sigma(x) > 0).all()


@pytest.mark.slow
@pytest.mark.parametrize("shared", [True, False])
def test_ensemble_equals_separate_sequentials_with_gradients(shared: bool) -> None:
    m, b = 4, 24
    mlps = [seq_mlp(IN, H, L).double() for _ in range(m)]
    ens = EnsembleCritic.from_sequentials(mlps).double()
    assert ens.members == m and ens.n_samples == m
    x = torch.randn(b, IN, dtype=torch.float64) if shared else torch.randn(m, b, IN).double()
    y = torch.randn(m, b, dtype=torch.float64)
    q = ens(x)
    assert q.shape == (m, b)
    ref = torch.stack([mlps[i](x if shared else x[i]).squeeze(-1) for i in range(m)])
    torch.testing.assert_close(q, ref, rtol=1e-12, atol=1e-12)
    # Sum of member losses: each member gets the gradient of its own loss.
    ((q - y) ** 2).mean(1).sum().backward()
    ((ref - y) ** 2).mean(1).sum().backward()
    for k in range(L + 1):
        for i in range(m):
            lin = mlps[i][2 * k]
            torch.testing.assert_close(
                ens.weights[k].grad[i], lin.weight.grad.T, rtol=1e-10, atol=1e-12
            )
            torch.testing.assert_close(
                ens.biases[k].grad[i, 0], lin.bias.grad, rtol=1e-10, atol=1e-12
            )


def test_ensemble_member_roundtrip_and_shape_checks() -> None:
    ens = EnsembleCritic(IN, H, L, members=3)
    x = torch.randn(5, IN)
    for i in range(3):
        torch.testing.assert_close(ens.member(i)(x).squeeze(-1), ens(x)[i])
    again = EnsembleCritic.from_sequentials([ens.member(i) for i in range(3)])
    assert torch.equal(again(x), ens(x))
    with pytest.raises(ValueError):
        ens(torch.randn(2, 5, IN))
    with pytest.raises(ValueError):
        ens(torch.randn(5, IN + 1))
    assert ens.dropout_rates() is None and float(ens.regularisation()) == 0.0


def test_mean_var_chunking_is_exact(monkeypatch: pytest.MonkeyPatch) -> None:
    ens = EnsembleCritic(IN, H, L, members=5)
    x = torch.randn(103, IN)
    full = ens.mean_var(x)
    monkeypatch.setattr(critics_base, "MAX_ROWS", 5 * 10)  # chunks of 10 rows
    chunked = ens.mean_var(x)
    torch.testing.assert_close(full, chunked)
    c = MCDropoutCritic(IN, H, L, n_samples=10)
    assert c.sigma(x).shape == (103,)


# --------------------------------------------------------------------------- concrete dropout


@pytest.mark.slow
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_concrete_batched_equals_reference_loop(dtype: torch.dtype) -> None:
    s, b = 6, 21
    c = ConcreteDropoutCritic(IN, H, L, p=0.2).to(dtype)
    with torch.no_grad():  # distinct rates per layer so a mix-up of layers shows
        c.p_logits.copy_(torch.logit(torch.tensor([0.05, 0.1, 0.2, 0.3], dtype=dtype)))
    x = torch.randn(b, IN, dtype=dtype)
    noise = c.sample_noise(s, b, generator=gen(5))
    q = c(x, s, noise=noise)
    ref = torch.stack([ref_concrete_pass(c, x, [n[i] for n in noise]) for i in range(s)])
    # Gal's eps (1e-7) perturbs the reference slightly in float64.
    torch.testing.assert_close(q, ref, rtol=1e-4, atol=1e-5)
    loop = torch.stack([c(x, 1, noise=[n[i : i + 1] for n in noise])[0] for i in range(s)])
    torch.testing.assert_close(q, loop, **tol(dtype))
    assert torch.equal(q, c(x, s, noise=c.sample_noise(s, b, generator=gen(5))))
    with torch.inference_mode():
        torch.testing.assert_close(c(x, s, generator=gen(5)), q.detach(), **tol(dtype))


def test_concrete_noise_is_logistic() -> None:
    c = ConcreteDropoutCritic(IN, H, L)
    noise = torch.cat([n.reshape(-1) for n in c.sample_noise(50, 100, generator=gen(1))])
    assert torch.isfinite(noise).all()
    u = torch.sigmoid(noise.double())
    assert abs(u.mean().item() - 0.5) < 0.003 and abs(u.var().item() - 1 / 12) < 0.002
    assert abs((u < 0.1).double().mean().item() - 0.1) < 0.003


def test_concrete_regulariser_matches_formula() -> None:
    wr, dr = 1e-2, 1e-3
    c = ConcreteDropoutCritic(IN, H, L, p=0.1, weight_reg=wr, dropout_reg=dr)
    with torch.no_grad():
        c.p_logits.copy_(torch.logit(torch.tensor([0.1, 0.2, 0.3, 0.4])))
    ref = 0.0
    for lin, p in zip(c.linears, [0.1, 0.2, 0.3, 0.4], strict=True):
        w = lin.weight.detach().double().numpy()
        k = lin.in_features
        ref += wr * (w**2).sum() / (1 - p) + dr * k * (p * np.log(p) + (1 - p) * np.log(1 - p))
    np.testing.assert_allclose(c.regularisation().item(), ref, rtol=1e-5)
    np.testing.assert_allclose(c.dropout_rates(), [0.1, 0.2, 0.3, 0.4], rtol=1e-6)


@pytest.mark.slow
def test_concrete_rates_learn_and_stay_in_unit_interval() -> None:
    # input_dropout=True: one learned rate per weight layer, the input layer's included.
    cfg = TrainConfig(
        critic="concrete_dropout", hidden=H, layers=L, dropout=0.2, input_dropout=True
    )
    c = make_critic(cfg, IN)
    assert isinstance(c, ConcreteDropoutCritic)
    start = c.dropout_rates()
    np.testing.assert_allclose(start, [0.2] * (L + 1), rtol=1e-6)
    default = make_critic(cfg.model_copy(update={"input_dropout": False}), IN)
    assert len(default.dropout_rates()) == L  # hidden layers only
    x, y = torch.randn(128, IN), torch.randn(128)
    loss = ((c(x, 2) - y) ** 2).mean() + c.regularisation()
    loss.backward()
    assert c.p_logits.grad is not None and (c.p_logits.grad != 0).all()
    opt = torch.optim.Adam(c.parameters(), lr=1e-2)
    for _ in range(20):
        opt.zero_grad()
        (((c(x, 2) - y) ** 2).mean() + c.regularisation()).backward()
        opt.step()
    rates = c.dropout_rates()
    assert all(0.0 < r < 1.0 for r in rates)
    assert all(abs(r - s) > 1e-3 for r, s in zip(rates, start, strict=True))
    assert (c.sigma(x) > 0).all()


# --------------------------------------------------------------------------- factories, actor


@pytest.mark.parametrize(
    ("name", "cls", "s"),
    [
        ("nn", NNCritic, 1),
        ("mc_dropout", MCDropoutCritic, 7),
        ("ensemble", EnsembleCritic, 3),
        ("concrete_dropout", ConcreteDropoutCritic, 7),
    ],
)
def test_make_critic(name: str, cls: type, s: int) -> None:
    cfg = TrainConfig(critic=name, hidden=H, layers=2, mc_samples=7, ensemble_size=3, dropout=0.3)
    c = make_critic(cfg, IN)
    assert type(c) is cls and c.n_samples == s and c.in_dim == IN
    if name == "ensemble":
        shapes = [tuple(w.shape) for w in c.weights]
        assert shapes == [(3, IN, H), (3, H, H), (3, H, 1)]
    else:
        assert [tuple(lin.weight.shape) for lin in c.linears] == [(H, IN), (H, H), (1, H)]
    x = torch.randn(9, IN)
    assert c.sigma(x).shape == (9,)
    assert c(x).shape == ((3 if name == "ensemble" else 1), 9)
    if name in {"mc_dropout", "concrete_dropout"}:
        # cfg.input_dropout is off by default: rates of the hidden layers' inputs only.
        assert c.dropout_rates() == pytest.approx([0.3] * 2, abs=1e-4)
        assert not c.input_dropout


# --------------------------------------------------------------------------- one row, many passes


@pytest.mark.parametrize("cls", [MCDropoutCritic, ConcreteDropoutCritic])
@pytest.mark.parametrize("shared", [False, True])
def test_one_row_many_passes_without_input_dropout(cls: type, shared: bool) -> None:
    """S passes of a single row (``n_candidates=1``) equal S one-pass calls with the same draws.

    Without input dropout the first layer's output is repeated over the samples; as a
    stride-0 view of one row the in-place mask and ReLU would write it S times (a crash).
    """
    s = 5
    c = cls(IN, H, L, input_dropout=False)
    x = torch.randn(1, IN, requires_grad=True)
    noise = c.sample_noise(s, 1, generator=gen(4))
    q = c(x, s, noise=noise, shared_masks=shared)
    assert q.shape == (s, 1)
    loop = torch.cat([c(x, 1, noise=[n[i : i + 1] for n in noise]) for i in range(s)])
    torch.testing.assert_close(q, loop, **tol(torch.float32))
    q.sum().backward()
    assert x.grad is not None and torch.isfinite(x.grad).all()
    with torch.inference_mode():
        torch.testing.assert_close(c(x.detach(), s, noise=noise), loop.detach())
        mean, var = c.mean_var(x.detach(), samples=s, generator=gen(5), shared_masks=shared)
    assert mean.shape == var.shape == (1,) and float(var) > 0


@pytest.mark.parametrize("cls", [MCDropoutCritic, ConcreteDropoutCritic])
def test_mean_var_with_more_samples_than_chunk_rows(cls: type) -> None:
    """More passes than ``MAX_ROWS`` shrinks each chunk to one row (the same b = 1 path)."""
    c = cls(IN, H, L, input_dropout=False)
    x = torch.randn(3, IN)
    s = MAX_ROWS + 7
    mean, var = c.mean_var(x, samples=s, generator=gen(6), shared_masks=True)
    noise = c.sample_noise(s, 1, generator=gen(6))
    with torch.inference_mode():
        ref_mean, ref_var = predictive(torch.cat([c(row[None], s, noise=noise) for row in x], 1))
    torch.testing.assert_close(mean, ref_mean)
    torch.testing.assert_close(var, ref_var)
