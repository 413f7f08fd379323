"""The SVI critic (worker/core/critics/svi.py) against bayesian-torch and explicit maths."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from worker.contract.config import TrainConfig
from worker.core.critics import SVICritic, make_critic, predictive
from worker.core.ddpg import DDPG, Dims
from worker.core.replay import synthetic_buffer

IN, H, L = 7, 16, 2


@pytest.fixture(autouse=True)
def _seed() -> None:
    torch.manual_seed(0)


def test_forward_is_the_sampled_networks_of_the_library_layers() -> None:
    """Each of the S passes is an MLP with w = mu + softplus(rho) * eps, the formula of
    bayesian-torch's LinearReparameterization.forward, with this draw's eps."""
    critic = SVICritic(IN, H, L, n_samples=4)
    x = torch.randn(9, IN)
    g = torch.Generator().manual_seed(3)
    ws = critic.sample_weights(4, g)
    q = critic(x, weights=ws)
    assert q.shape == (4, 9)
    g = torch.Generator().manual_seed(3)
    for s in range(4):
        h = x
        for k, lin in enumerate(critic.linears):
            eps_w = ws[k][0][s].T  # recover eps from the sample: (w - mu) / sigma
            eps_w = (eps_w - lin.mu_weight) / F.softplus(lin.rho_weight)
            eps_b = (ws[k][1][s, 0] - lin.mu_bias) / F.softplus(lin.rho_bias)
            w = lin.mu_weight + F.softplus(lin.rho_weight) * eps_w
            b = lin.mu_bias + F.softplus(lin.rho_bias) * eps_b
            h = F.linear(h, w, b)
            if k < len(critic.linears) - 1:
                h = torch.relu(h)
        torch.testing.assert_close(q[s], h[:, 0], rtol=1e-5, atol=1e-5)
    # The draws are standard normal (a broken reparameterisation would not be).
    eps = (ws[1][0].transpose(1, 2) - critic.linears[1].mu_weight) / F.softplus(
        critic.linears[1].rho_weight
    )
    eps = eps.detach()
    assert abs(float(eps.mean())) < 0.1 and abs(float(eps.std()) - 1.0) < 0.1


@pytest.mark.slow
def test_same_generator_same_networks_and_library_forward_has_same_law() -> None:
    critic = SVICritic(IN, H, L)
    x = torch.randn(5, IN)
    a = critic(x, 3, generator=torch.Generator().manual_seed(1))
    b = critic(x, 3, generator=torch.Generator().manual_seed(1))
    torch.testing.assert_close(a, b)
    # bayesian-torch's own forward (one network per call) has the same distribution: compare
    # the mean and std of many passes of one input row.
    ours = critic(x[:1], 4000, generator=torch.Generator().manual_seed(2))[:, 0]
    theirs = []
    with torch.no_grad():
        for _ in range(4000):
            h = x[:1]
            for k, lin in enumerate(critic.linears):
                h = lin(h, return_kl=False)
                if k < len(critic.linears) - 1:
                    h = torch.relu(h)
            theirs.append(float(h[0, 0]))
    theirs_t = torch.tensor(theirs)
    se = float(theirs_t.std()) / math.sqrt(4000)
    assert abs(float(ours.mean()) - float(theirs_t.mean())) < 5 * math.sqrt(2) * se
    assert abs(float(ours.std()) / float(theirs_t.std()) - 1.0) < 0.1


def test_kl_is_the_closed_form_and_regularisation_divides_by_n() -> None:
    critic = SVICritic(IN, H, L, n_data=250, prior_sigma=0.5)
    total = 0.0
    for lin in critic.linears:
        for mu, rho in ((lin.mu_weight, lin.rho_weight), (lin.mu_bias, lin.rho_bias)):
            s = F.softplus(rho).detach().double().numpy()
            m = mu.detach().double().numpy()
            # KL(N(m, s^2) || N(0, 0.5^2)) per weight.
            total += float(np.sum(np.log(0.5 / s) + (s**2 + m**2) / (2 * 0.25) - 0.5))
    assert float(critic.kl()) == pytest.approx(total, rel=1e-5)
    assert float(critic.regularisation()) == pytest.approx(total / 250, rel=1e-5)
    # It is differentiable in rho (the ELBO trains the posterior's spread).
    critic.regularisation().backward()
    assert critic.linears[0].rho_weight.grad.abs().sum() > 0


def test_mean_var_uses_one_set_of_networks_for_every_chunk() -> None:
    critic = SVICritic(IN, H, L, n_samples=10)
    x = torch.randn(700, IN)  # MAX_ROWS // 10 = 204 rows per chunk: 4 chunks
    mean, var = critic.mean_var(x, generator=torch.Generator().manual_seed(5))
    ws = critic.sample_weights(10, torch.Generator().manual_seed(5))
    with torch.no_grad():
        ref_mean, ref_var = predictive(critic(x, weights=ws))
    torch.testing.assert_close(mean, ref_mean)
    torch.testing.assert_close(var, ref_var)
    assert float(var.min()) > 0


def test_make_critic_and_a_ddpg_update_with_svi() -> None:
    cfg = TrainConfig(critic="svi", hidden=32, layers=2, buffer_size=5000, task="reach_2d")
    assert cfg.goal_selection == "argmax"  # svi has a predictive variance
    critic = make_critic(cfg, IN)
    assert isinstance(critic, SVICritic) and critic.kl_weight == 1 / 5000
    dims = Dims(obs=4, goal=2, act=2)
    agent = DDPG(cfg, dims, reward_max=1.0, seed=0)
    buf = synthetic_buffer(20, 50, dims.obs, dims.goal, dims.act)
    before = {k: v.clone() for k, v in agent.critic.state_dict().items()}
    for batch in agent.batches(buf, 3):
        stats = agent.update(batch)
    assert math.isfinite(stats["critic_loss"])
    after = agent.critic.state_dict()
    assert set(after) == set(before)  # only mu and rho are state (eps buffers are not)
    assert any(not torch.equal(before[k], after[k]) for k in after if "rho" in k)
    agent.update_targets()
    assert agent.batch_sigma(buf) > 0


@pytest.mark.slow
def test_svi_learns_a_regression_and_is_more_uncertain_away_from_data() -> None:
    """Trained on y = sin(3x) for x in [-1, 1], its predictive std is larger at x = 3 than
    inside the data, and its mean fits the data; an untrained critic does not fit."""
    g = torch.Generator().manual_seed(0)
    x = torch.rand(256, 1, generator=g) * 2 - 1
    y = torch.sin(3 * x[:, 0])
    critic = SVICritic(1, 32, 2, n_samples=50, n_data=256)
    opt = torch.optim.Adam(critic.parameters(), lr=1e-2)
    for _ in range(1500):
        # Gaussian likelihood with noise std 0.1: the mean squared error / (2 * 0.01).
        mse = (critic(x, generator=g)[0] - y).square().mean()
        loss = 50 * mse + critic.regularisation()
        opt.zero_grad()
        loss.backward()
        opt.step()
    mean, var = critic.mean_var(x, 50, g)
    assert float((mean - y).square().mean()) < 0.02
    _, var_far = critic.mean_var(torch.full((1, 1), 3.0), 50, g)
    assert float(var_far.sqrt()) > 2 * float(var.sqrt().mean())
