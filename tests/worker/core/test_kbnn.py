"""KBNN (worker/core/bnn/kbnn.py, moments.py) against closed forms and Monte Carlo.

- one linear layer, deterministic inputs: the sequential KBNN update is the Kalman filter of
  Bayesian linear regression, so after N points its weights are the batch BLR posterior;
- the activation moments (ReLU exact, sigmoid via probit) against Monte Carlo estimates;
- a whole layer's forward moments against sampled weights and inputs.
"""

from __future__ import annotations

import math

import pytest
import scipy.special
import torch

from worker.core.bnn.kbnn import KBNN
from worker.core.bnn.moments import PROBIT_LAMBDA, activation_moments, norm_cdf, owens_t

F64 = torch.float64


def _blr(x: torch.Tensor, y: torch.Tensor, prior_var: float, noise: float):
    """Batch Bayesian linear regression with a bias feature: posterior mean and covariance."""
    phi = torch.cat([x, torch.ones(len(x), 1, dtype=F64)], 1)
    prec = torch.eye(phi.shape[1], dtype=F64) / prior_var + phi.T @ phi / noise
    cov = torch.linalg.inv(prec)
    return cov @ phi.T @ y / noise, cov


def test_one_linear_layer_equals_bayesian_linear_regression() -> None:
    g = torch.Generator().manual_seed(0)
    x = torch.randn(40, 3, dtype=F64, generator=g)
    w_true = torch.tensor([1.0, -2.0, 0.5], dtype=F64)
    y = x @ w_true + 0.3 + 0.1 * torch.randn(40, dtype=F64, generator=g)
    kb = KBNN([3, 1], output="linear", noise=0.01, prior_var=2.0, init_std=0.0)
    for i in range(len(x)):
        kb.update(x[i], y[i])
        mean, cov = _blr(x[: i + 1], y[: i + 1], 2.0, 0.01)  # the filter after i + 1 points
        torch.testing.assert_close(kb.layers[0].m[0], mean, rtol=0, atol=1e-9)
        torch.testing.assert_close(kb.layers[0].c[0], cov, rtol=0, atol=1e-9)
    # The predictive distribution is BLR's: phi^T mu and phi^T Sigma phi (noise-free output).
    xq = torch.randn(5, 3, dtype=F64, generator=g)
    phi = torch.cat([xq, torch.ones(5, 1, dtype=F64)], 1)
    mu, var = kb.predict(xq)
    torch.testing.assert_close(mu[:, 0], phi @ mean, rtol=0, atol=1e-9)
    torch.testing.assert_close(var[:, 0], ((phi @ cov) * phi).sum(1), rtol=0, atol=1e-9)
    # And it learned the line: the posterior mean is near the true weights.
    assert (mean[:3] - w_true).abs().max() < 0.05


def test_linear_layer_outputs_are_independent_filters() -> None:
    """Two linear outputs of one layer with deterministic inputs: two separate BLRs."""
    g = torch.Generator().manual_seed(1)
    x = torch.randn(25, 2, dtype=F64, generator=g)
    y = torch.stack([x[:, 0] - x[:, 1], 2 * x[:, 1] + 1], 1)
    kb = KBNN([2, 2], output="linear", noise=0.1, prior_var=1.0, init_std=0.0)
    for i in range(len(x)):
        kb.update(x[i], y[i])
    for out in range(2):
        mean, cov = _blr(x, y[:, out], 1.0, 0.1)
        torch.testing.assert_close(kb.layers[0].m[out], mean, rtol=0, atol=1e-9)
        torch.testing.assert_close(kb.layers[0].c[out], cov, rtol=0, atol=1e-9)


def test_owens_t_against_scipy() -> None:
    h = torch.tensor([-3.0, -1.0, 0.0, 0.5, 2.0, 4.0], dtype=F64)
    for a in (0.05, 0.3, 0.7, 1.0):
        ref = torch.tensor(scipy.special.owens_t(h.numpy(), a), dtype=F64)
        torch.testing.assert_close(owens_t(h, torch.tensor(a, dtype=F64)), ref, rtol=0, atol=1e-12)


CASES = [(0.0, 1.0), (1.5, 0.3), (-2.0, 4.0), (0.3, 0.01), (-0.5, 25.0)]


def _mc(mu: float, var: float, f, n: int = 1_000_000):
    g = torch.Generator().manual_seed(7)
    a = mu + math.sqrt(var) * torch.randn(n, dtype=F64, generator=g)
    z = f(a)
    return a, z, n


@pytest.mark.parametrize(("mu", "var"), CASES)
def test_relu_moments_against_monte_carlo(mu: float, var: float) -> None:
    mean, v, slope = activation_moments(
        torch.tensor(mu, dtype=F64), torch.tensor(var, dtype=F64), "relu"
    )
    a, z, n = _mc(mu, var, torch.relu)
    se = z.std() / math.sqrt(n)
    assert abs(mean - z.mean()) < 5 * se
    assert abs(v - z.var()) < 5 * (z - z.mean()).square().std() / math.sqrt(n)
    # Cov(a, relu(a)) = Var(a) E[relu'(a)] (Stein's lemma).
    cov = ((a - a.mean()) * (z - z.mean())).mean()
    assert abs(var * slope - cov) < 5 * ((a - a.mean()) * (z - z.mean())).std() / math.sqrt(n)


@pytest.mark.slow
@pytest.mark.parametrize(("mu", "var"), CASES)
def test_probit_moments_against_monte_carlo(mu: float, var: float) -> None:
    """The sigmoid's closed forms are exact for Phi(lambda a): check them tightly."""
    mean, v, slope = activation_moments(
        torch.tensor(mu, dtype=F64), torch.tensor(var, dtype=F64), "sigmoid"
    )
    a, z, n = _mc(mu, var, lambda t: norm_cdf(PROBIT_LAMBDA * t))
    assert abs(mean - z.mean()) < 5 * z.std() / math.sqrt(n)
    assert abs(v - z.var()) < 5 * (z - z.mean()).square().std() / math.sqrt(n)
    cov = ((a - a.mean()) * (z - z.mean())).mean()
    assert abs(var * slope - cov) < 5 * ((a - a.mean()) * (z - z.mean())).std() / math.sqrt(n)


@pytest.mark.parametrize(("mu", "var"), CASES)
def test_sigmoid_moments_within_the_probit_approximation(mu: float, var: float) -> None:
    """Against the true logistic sigmoid: within the probit approximation's error (0.018)."""
    mean, v, _ = activation_moments(
        torch.tensor(mu, dtype=F64), torch.tensor(var, dtype=F64), "sigmoid"
    )
    _, z, _ = _mc(mu, var, torch.sigmoid)
    assert abs(mean - z.mean()) < 0.02
    assert abs(v.sqrt() - z.std()) < 0.02


@pytest.mark.slow
def test_layer_forward_moments_against_sampling() -> None:
    """A ReLU layer with Gaussian weights and a Gaussian input: E[a], Cov(a) exact; the
    output's mean and variance exact (moment matching); its covariance to first order."""
    g = torch.Generator().manual_seed(3)
    kb = KBNN([3, 4, 1], prior_var=0.2, generator=g)
    layer = kb.layers[0]
    mu_z = torch.tensor([[0.5, -1.0, 2.0, 1.0]], dtype=F64)  # last entry: the bias input
    chol = torch.tensor(
        [[0.3, 0, 0, 0], [0.1, 0.4, 0, 0], [-0.2, 0.1, 0.5, 0], [0, 0, 0, 0]], dtype=F64
    )
    c_z = (chol @ chol.T).unsqueeze(0)
    mu_a, c_a, mean, c_out, _ = KBNN._layer_forward(layer, mu_z, c_z)

    n = 400_000
    z = mu_z + torch.randn(n, 4, dtype=F64, generator=g) @ chol.T
    w = layer.m + torch.linalg.cholesky(layer.c).unsqueeze(0).matmul(
        torch.randn(n, 4, 4, 1, dtype=F64, generator=g)
    ).squeeze(-1)  # [n, H, D]
    a = (w * z.unsqueeze(1)).sum(-1)
    torch.testing.assert_close(mu_a[0], a.mean(0), rtol=0, atol=0.02)
    torch.testing.assert_close(c_a[0], torch.cov(a.T), rtol=0, atol=0.03)
    # The output: moment matching treats a as the Gaussian N(mu_a, C_a) (a product of
    # Gaussians is not one); against that Gaussian the mean and variance are exact and the
    # covariance is right to first order in the correlations.
    a_gauss = mu_a[0] + torch.randn(n, 4, dtype=F64, generator=g) @ torch.linalg.cholesky(c_a[0]).T
    out = torch.relu(a_gauss)
    torch.testing.assert_close(mean[0], out.mean(0), rtol=0, atol=0.005)
    torch.testing.assert_close(torch.diagonal(c_out[0]), out.var(0), rtol=0, atol=0.01)
    torch.testing.assert_close(c_out[0], torch.cov(out.T), rtol=0, atol=0.05)


@pytest.mark.slow
def test_kbnn_learns_xor_like_data_without_gradients() -> None:
    """A small ReLU KBNN classifies a non-linear problem after a few online passes, and a
    network whose backward pass did nothing (zero-epoch fit) cannot."""
    g = torch.Generator().manual_seed(0)
    x = torch.rand(300, 2, dtype=F64, generator=g) * 2 - 1
    y = ((x[:, 0] * x[:, 1]) > 0).to(F64)
    kb = KBNN([2, 16, 16, 1], noise=0.01, generator=torch.Generator().manual_seed(0))
    untrained = ((kb.predict(x)[0][:, 0] > 0.5) == (y == 1)).to(F64).mean()
    kb.fit(x, y, epochs=3, generator=g)
    acc = ((kb.predict(x)[0][:, 0] > 0.5) == (y == 1)).to(F64).mean()
    assert acc > 0.9 > untrained
    # The weight covariances stay symmetric positive definite through the updates.
    for layer in kb.layers:
        assert torch.linalg.eigvalsh(layer.c).min() > 0
