"""TD targets and predictions follow eqs. 3, 7 and 11 (reference computations)."""

import numpy as np
import pytest
import torch

from worker.contract.config import TrainConfig
from worker.core import ddpg
from worker.core.ddpg import DDPG, Dims, Policy
from worker.core.replay import synthetic_buffer

DIMS = Dims(obs=10, goal=3, act=4)
B = 32


def agent(**kw: object) -> DDPG:
    torch.manual_seed(0)
    cfg = TrainConfig(hidden=32, layers=2, **kw)
    return DDPG(cfg, DIMS, reward_max=1.0, seed=0)


def inputs(n: int = 1, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(n, B, DIMS.obs + DIMS.goal, generator=g)
    u = torch.rand(n, B, DIMS.act, generator=g) * 2 - 1
    r = -torch.randint(0, 2, (n, B), generator=g).float()
    return x, u, r


def test_eq3_target_for_nn_critic() -> None:
    a = agent(critic="nn")
    x, _, r = inputs()
    y = a.td_target(r, x)
    with torch.no_grad():
        q2 = a.critic_targ(torch.cat([x[0], a.actor_targ(x[0])], -1))[0]
    ref = torch.clamp(r[0] + a.cfg.gamma * q2, -1 / (1 - a.cfg.gamma), 0.0)
    assert torch.allclose(y[0], ref)


@pytest.mark.parametrize("networks", [1, 4])
def test_eq7_target_is_the_mc_mean_of_the_target_critic(networks: int) -> None:
    """Each block of B / networks rows: the mean over 8 sampled target networks of its own."""
    a = agent(critic="mc_dropout", dropout=0.3, target_samples=8)
    x, _, r = inputs()
    state = a.generator.get_state()
    y = a.td_target(r, x, networks=networks)
    # Reference: replay the same masks, one single pass per (block, network) in a loop.
    a.generator.set_state(state)
    rows = B // networks
    with torch.no_grad():
        xa2 = torch.cat([x[0], a.actor_targ(x[0])], -1)
        masks = a.critic_targ.sample_noise(8, networks, a.generator)

        def mc_mean(rows_of: int, block: int) -> torch.Tensor:
            """Eq. 7's mean for rows of block ``rows_of`` under block ``block``'s networks."""
            xb = xa2[rows_of * rows : (rows_of + 1) * rows]
            net = [[m[n : n + 1, block : block + 1] for m in masks] for n in range(8)]
            return torch.stack([a.critic_targ(xb, 1, noise=theta)[0] for theta in net]).mean(0)

        ref_q = torch.cat([mc_mean(j, j) for j in range(networks)])
    ref = torch.clamp(r[0] + a.cfg.gamma * ref_q, -1 / (1 - a.cfg.gamma), 0.0)
    assert torch.allclose(y[0], ref, atol=1e-6)
    if networks > 1:  # each block has its own draws of the target networks
        assert not torch.allclose(mc_mean(1, 1), mc_mean(1, 0), atol=1e-3)


def test_targets_are_clipped_to_the_return_range() -> None:
    a = agent(critic="nn")
    x, _, _ = inputs()
    y_high = a.td_target(torch.full((1, B), 50.0), x)
    y_low = a.td_target(torch.full((1, B), -500.0), x)
    assert torch.all(y_high == 0.0)
    assert torch.allclose(y_low, torch.full_like(y_low, -1 / (1 - a.cfg.gamma)))


def test_obstacle_targets_clip_at_both_penalties() -> None:
    cfg = TrainConfig(task="reach_obstacle", hidden=32, layers=2, alpha1=1.0, alpha2=2.0)
    a = DDPG(cfg, DIMS, reward_max=cfg.alpha1 + cfg.alpha2, seed=0)
    x, _, _ = inputs()
    y = a.td_target(torch.full((1, B), -1e4), x)
    assert torch.allclose(y, torch.full_like(y, -3.0 / (1 - cfg.gamma)))


def test_eq11_prediction_adds_rho_sigma() -> None:
    a = agent(critic="mc_dropout", dropout=0.2, ucb_rho=0.7, mc_samples=6)
    x, u, _ = inputs()
    xa = torch.cat([x, u], -1)
    state = a.generator.get_state()
    pred, sigma = a.critic_prediction(xa)
    a.generator.set_state(state)
    with torch.no_grad():
        masks = a.critic.sample_noise(6, B, a.generator)
        q = np.stack(
            [a.critic(xa[0], 1, noise=[m[n : n + 1] for m in masks])[0].numpy() for n in range(6)]
        )
    mean = q.mean(0)
    std = np.sqrt((q**2).mean(0) - mean**2)  # eq. 6
    assert sigma is not None
    assert np.allclose(sigma.detach().numpy(), std, atol=1e-5)
    assert np.allclose(pred[0].detach().numpy(), mean + 0.7 * std, atol=1e-5)
    # The UCB term is differentiable: it pulls on sigma (paper IV-B).
    pred.sum().backward()
    assert all(p.grad is not None for p in a.critic.parameters())


def test_without_rho_dropout_prediction_is_one_pass() -> None:
    a = agent(critic="mc_dropout", dropout=0.2)
    x, u, _ = inputs()
    pred, sigma = a.critic_prediction(torch.cat([x, u], -1))
    assert pred.shape == (1, B) and sigma is None


def test_ensemble_members_use_their_own_targets_and_batches() -> None:
    a = agent(critic="ensemble", ensemble_size=3)
    x, u, r = inputs(n=3)
    y = a.td_target(r, x)
    with torch.no_grad():
        for m in range(3):
            member = a.critic_targ.member(m)
            q2 = member(torch.cat([x[m], a.actor_targ(x[m])], -1))[:, 0]
            ref = torch.clamp(r[m] + a.cfg.gamma * q2, -1 / (1 - a.cfg.gamma), 0.0)
            assert torch.allclose(y[m], ref, atol=1e-6)
    pred, _ = a.critic_prediction(torch.cat([x, u], -1))
    assert pred.shape == (3, B)


@pytest.mark.parametrize("critic", ["nn", "ensemble"])
def test_burst_batches_carry_the_targets_of_their_own_rows(
    critic: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    """One batched target pass per group == eq. 3 computed per update on the same rows."""
    monkeypatch.setattr(ddpg, "TARGET_ROWS", 64)  # groups of 2 nn updates; 1 for the ensemble
    a = agent(critic=critic, ensemble_size=3, batch_size=B, learner_precision="float32")
    buf = synthetic_buffer(10, 20, DIMS.obs, DIMS.goal, DIMS.act, goal_scale=0.05)
    rng = np.random.default_rng()
    rng.bit_generator.state = a.rng.bit_generator.state
    n = 3 if critic == "ensemble" else 1
    k = 2 if critic == "nn" else 1
    got = list(a.batches(buf, 5))
    assert len(got) == 5
    refs = []
    for size in [k, k, 1] if critic == "nn" else [1] * 5:  # the draws, group by group
        raw = buf.sample(n * size * B, rng)
        for i in range(size):
            rows = np.concatenate([np.arange(B) + (m * size + i) * B for m in range(n)])
            pick = {key: v[rows] for key, v in raw.items()}
            x = a.policy.inputs(pick["o"], pick["g"]).view(n, B, -1)
            x2 = a.policy.inputs(pick["o2"], pick["g"]).view(n, B, -1)
            r = torch.from_numpy(pick["r"]).view(n, B)
            refs.append((x, torch.from_numpy(pick["u"]).view(n, B, -1), a.td_target(r, x2)))
    for batch, (x, u, y) in zip(got, refs, strict=True):
        assert torch.equal(batch.x, x) and torch.equal(batch.u, u)
        assert torch.allclose(batch.y, y, atol=1e-5)
        assert batch.y.shape == (n, B)


def test_polyak_update() -> None:
    a = agent(critic="nn", tau=0.25)
    before = [p.clone() for p in a.critic_targ.parameters()]
    with torch.no_grad():
        for p in a.critic.parameters():
            p.add_(1.0)
    a.update_targets()
    for b, t, s in zip(before, a.critic_targ.parameters(), a.critic.parameters(), strict=True):
        assert torch.allclose(t, 0.75 * b + 0.25 * s)


def test_numpy_acting_matches_the_torch_actor() -> None:
    a = agent(critic="nn")
    rng = np.random.default_rng(0)
    a.policy.o_norm.update(rng.normal(size=(100, DIMS.obs)))
    a.policy.g_norm.update(rng.normal(size=(100, DIMS.goal)))
    o, g = rng.normal(size=DIMS.obs), rng.normal(size=DIMS.goal)
    with torch.no_grad():
        ref = a.actor(a.policy.inputs(o[None], g[None]))[0].numpy()
    assert np.allclose(a.policy.act(o, g, None), ref, atol=1e-5)
    # After a weight change, load_state refreshes the frozen numpy weights.
    snap = Policy(a.cfg, DIMS)
    snap.load_state(a.policy.export_state())
    snap.act(o, g, None)
    with torch.no_grad():
        for p in a.actor.parameters():
            p.mul_(2.0)
        ref2 = a.actor(a.policy.inputs(o[None], g[None]))[0].numpy()
    snap.load_state(a.policy.export_state())
    assert np.allclose(snap.act(o, g, None), ref2, atol=1e-5)
    noisy = snap.act(o, g, np.random.default_rng(1))
    assert noisy.shape == (DIMS.act,) and np.all(np.abs(noisy) <= 1.0)


@pytest.mark.parametrize(("masks", "groups"), [("network", 1), ("row", B)])
def test_dropout_actor_q_draws_its_masks_per_group(masks: str, groups: int) -> None:
    """The actor's Q, replayed exactly: ``'network'`` is one sampled network theta ~ q(theta)
    for the batch (one mask group), so two equal rows get equal values; ``'row'`` a mask per
    row (G = B), so they differ."""
    a = agent(critic="mc_dropout", dropout=0.3, learner_masks=masks)
    x, u, _ = inputs()
    xa = torch.cat([x[0], u[0]], -1)
    xa[7] = xa[3]
    replay = torch.Generator()
    replay.set_state(a.generator.get_state())
    q = a.actor_q(xa)
    assert torch.equal(q, a.critic(xa, 1, noise=a.critic.sample_noise(1, groups, replay)))
    assert bool(q[0, 7] == q[0, 3]) == (masks == "network")


def test_row_masks_give_each_row_its_own_target_networks() -> None:
    """``learner_masks='row'``: eq. 7's target draws a mask per row (G = B), replayed exactly,
    and the batch's mean target varies less between draws than with one shared network."""
    a = agent(critic="mc_dropout", dropout=0.3, target_samples=2, learner_masks="row")
    x, _, r = inputs()
    state = a.generator.get_state()
    y = a.td_target(r, x)
    a.generator.set_state(state)
    with torch.no_grad():
        xa2 = torch.cat([x[0], a.actor_targ(x[0])], -1)
        q2 = a.critic_targ(xa2, 2, noise=a.critic_targ.sample_noise(2, B, a.generator))
    ref = torch.clamp(r[0] + a.cfg.gamma * q2.mean(0), -1 / (1 - a.cfg.gamma), 0.0)
    assert torch.allclose(y[0], ref, atol=1e-6)

    def spread(masks: str) -> float:  # std over draws of the batch's mean target
        b = agent(critic="mc_dropout", dropout=0.3, learner_masks=masks)
        return torch.stack([b.td_target(r, x).mean() for _ in range(200)]).std().item()

    assert spread("row") < 0.5 * spread("network")


def test_row_masks_need_a_dropout_critic() -> None:
    with pytest.raises(ValueError, match="per-row masks need a dropout critic"):
        TrainConfig(critic="ensemble", learner_masks="row")
    assert TrainConfig(critic="concrete_dropout", learner_masks="row").learner_masks == "row"


def test_ensemble_actor_q_samples_one_member_unbiasedly() -> None:
    a = agent(critic="ensemble", ensemble_size=4)
    x, u, _ = inputs()
    xa = torch.cat([x[0], u[0]], -1)
    with torch.no_grad():
        full = a.critic(xa)  # [M, B]
        for m in range(4):
            assert torch.allclose(a.critic.forward_member(xa, m)[0], full[m], atol=1e-6)
            ref = a.critic.member(m)(xa)[:, 0]
            assert torch.allclose(a.critic.forward_member(xa, m)[0], ref, atol=1e-6)
    # The mean of the members' input gradients is the predictive mean's gradient (eq. 8).
    xa = xa.clone().requires_grad_(True)
    grads = []
    for m in range(4):
        (g,) = torch.autograd.grad(a.critic.forward_member(xa, m).sum(), xa)
        grads.append(g)
    (g_mean,) = torch.autograd.grad(a.critic(xa).mean(0).sum(), xa)
    assert torch.allclose(torch.stack(grads).mean(0), g_mean, atol=1e-6)
    mean_agent = agent(critic="ensemble", ensemble_size=4, actor_q="mean")
    assert torch.allclose(mean_agent.actor_q(xa)[0], mean_agent.critic(xa).mean(0))
