"""DDPG (Lillicrap et al. 2015) with a Bayesian critic, as in paper Sections II-A and IV.

Which TD error each critic is trained with:

- ``nn``: eq. 3, ``r + gamma * Q'(s', pi'(s')) - Q(s, a)``; the max over
  a_{t+1} is DDPG's target actor.
- ``mc_dropout`` / ``concrete_dropout``: eq. 7, the target is the MC mean of
  the target critic, ``E_q[Q'(s', pi'(s'))]``, estimated with
  ``target_samples`` stochastic passes (one pass is already an unbiased
  estimate of that mean, so the default is 1); the prediction is one
  stochastic pass (the MC Dropout training objective). With ``ucb_rho > 0``
  the prediction becomes ``E_q[Q(s, a)] + rho * sigma_q(Q(s, a))`` (eq. 11),
  which needs sigma, so ``mc_samples`` passes are run for it.
- ``ensemble``: every member m is trained with eq. 3 against its own target
  network on its own independently sampled batch; the members' losses are
  summed so each member's gradient is exactly its own loss's gradient.

Targets are clipped to ``[-r_max / (1 - gamma), 0]``, the range of the
discounted return of the task's non-positive rewards.

The actor maximises the critic's predictive mean (eqs. 5, 8). By default
(``actor_q='sample'``) each update uses one stochastic pass of a dropout
critic or one uniformly drawn ensemble member: either's gradient is an
unbiased estimate of the gradient of the mean, at 1/N or 1/M of the cost;
``actor_q='mean'`` averages all passes or members.
"""

from __future__ import annotations

import contextlib
import copy
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from worker.contract.config import TrainConfig
from worker.core.actor import make_actor
from worker.core.critics import Critic, make_critic, predictive
from worker.core.device import resolve_device
from worker.core.normalizer import Normalizer
from worker.core.precision import full_precision, learner_autocast, resolve
from worker.core.replay import HERBuffer

#: Rows of one batched TD-target pass (:meth:`DDPG.batches`): 16 nn / dropout batches of 256,
#: or 3 updates of the M = 5 ensemble's batches; a few MB of activations.
TARGET_ROWS = 4096


@dataclass
class Dims:
    obs: int
    goal: int
    act: int


@dataclass
class Batch:
    """One update's replay batch; ``n`` = M independent batches for the ensemble, else 1."""

    x: torch.Tensor  # [n, B, obs + goal]: normalised (s, g)
    u: torch.Tensor  # [n, B, act]
    y: torch.Tensor  # [n, B]: TD target (eqs. 3, 7), from the burst's target networks


class Policy:
    """Actor + critic + normalisers: everything an episode's rollout needs.

    The trainer keeps one live ``Policy`` for learning and hands the
    collector a copy (``export_state`` -> ``load_state``) before each update
    burst, so rollouts never read weights that are being written.
    """

    def __init__(self, cfg: TrainConfig, dims: Dims, device: torch.device | None = None) -> None:
        self.cfg = cfg
        self.dims = dims
        #: Where the networks live: the CPU for rollouts, the learner's device for learning.
        self.device = torch.device("cpu") if device is None else device
        self.actor: nn.Module = make_actor(cfg, dims.obs + dims.goal, dims.act).to(self.device)
        self.critic: Critic = make_critic(cfg, dims.obs + dims.goal + dims.act).to(self.device)
        self.o_norm = Normalizer(dims.obs, clip=cfg.norm_clip)
        self.g_norm = Normalizer(dims.goal, clip=cfg.norm_clip)
        self._np_actor: list[tuple[np.ndarray, np.ndarray]] | None = None

    # --- inputs -------------------------------------------------------------
    def inputs(self, o: np.ndarray, g: np.ndarray) -> torch.Tensor:
        """Normalised, clipped actor input ``[o_n, g_n]`` as float32, on the CPU."""
        o = np.clip(o, -self.cfg.clip_obs, self.cfg.clip_obs)
        g = np.clip(g, -self.cfg.clip_obs, self.cfg.clip_obs)
        return torch.from_numpy(np.concatenate([self.o_norm(o), self.g_norm(g)], axis=-1))

    # --- acting ----------------------------------------------------------------
    @torch.inference_mode()
    def act(self, o: np.ndarray, g: np.ndarray, rng: np.random.Generator | None) -> np.ndarray:
        """Deterministic action, or DDPG+HER exploration when ``rng`` is given:
        Gaussian noise (``noise_eps``) and, with probability ``random_eps``, a
        uniformly random action."""
        u = self._act_numpy(o, g)
        if rng is None:
            return u
        u = np.clip(u + self.cfg.noise_eps * rng.standard_normal(u.shape), -1.0, 1.0)
        if rng.random() < self.cfg.random_eps:
            u = rng.uniform(-1.0, 1.0, u.shape)
        return u.astype(np.float32)

    def _act_numpy(self, o: np.ndarray, g: np.ndarray) -> np.ndarray:
        """The actor's forward pass in numpy on a frozen copy of its weights.

        One action per env step is latency-bound: torch's per-op dispatch costs
        more than the arithmetic, and numpy on a [1, in] row is several times
        faster. :meth:`load_state` refreshes the copy.
        """
        if self._np_actor is None:
            self._np_actor = [
                (lin.weight.detach().cpu().numpy().T.copy(), lin.bias.detach().cpu().numpy().copy())
                for lin in [*self.actor.hidden_layers, self.actor.out]
            ]
        h = self.inputs(o, g).numpy()
        *hidden, (w_out, b_out) = self._np_actor
        for w, b in hidden:
            h = np.maximum(h @ w + b, 0.0)
        return (self.actor.max_action * np.tanh(h @ w_out + b_out)).astype(np.float32)

    @torch.inference_mode()
    def goal_uncertainty(
        self, o: np.ndarray, goals: np.ndarray, generator: torch.Generator
    ) -> np.ndarray:
        """sigma(Q | s_0, g_i, pi(s_0, g_i)) for every goal (paper IV-A).

        Dropout critics sample N networks theta_n once and evaluate every goal
        with the same N (eqs. 5, 6 as written: masks shared by all rows). The
        candidates are then compared under common random numbers, so the
        argmax reflects the critic's uncertainty rather than which candidate
        drew lucky masks, and a grid is a smooth map instead of per-cell noise.
        """
        x = self.inputs(np.broadcast_to(o, (len(goals), o.shape[-1])), goals).to(self.device)
        a = self.actor(x)
        return (
            self.critic.sigma(
                torch.cat([x, a], -1), self.cfg.mc_samples, generator, shared_masks=True
            )
            .cpu()
            .numpy()
            .astype(np.float64)
        )

    def export_state(self) -> dict[str, Any]:
        """Weights (as numpy, cheap to pickle) and normaliser statistics."""
        return {
            "actor": {k: _numpy(v) for k, v in self.actor.state_dict().items()},
            "critic": {k: _numpy(v) for k, v in self.critic.state_dict().items()},
            "o_norm": self.o_norm.state_dict(),
            "g_norm": self.g_norm.state_dict(),
        }

    def load_state(self, state: dict[str, Any]) -> None:
        """Load :meth:`export_state`; without ``critic`` (an evaluation's acting snapshot)
        the critic is left as it is."""
        self.actor.load_state_dict({k: torch.from_numpy(v) for k, v in state["actor"].items()})
        if "critic" in state:
            critic = {k: torch.from_numpy(v) for k, v in state["critic"].items()}
            self.critic.load_state_dict(critic)
        self.o_norm.load_state_dict(state["o_norm"])
        self.g_norm.load_state_dict(state["g_norm"])
        self._np_actor = None


def _numpy(t: torch.Tensor) -> np.ndarray:
    """A CPU numpy copy of a tensor (``.cpu()`` is free for a tensor on the CPU)."""
    return t.detach().cpu().numpy().copy()


class DDPG:
    """The learner: online and target networks, optimisers and the update rule.

    The networks live on ``cfg.device`` (:mod:`worker.core.device`); replay sampling, the
    normalisers and the random generator stay on the CPU, and each group of batches is moved
    to the device once (:meth:`batches`).
    """

    def __init__(self, cfg: TrainConfig, dims: Dims, reward_max: float, seed: int) -> None:
        self.cfg = cfg
        self.device = resolve_device(cfg.device)
        self.policy = Policy(cfg, dims, self.device)
        self.actor_targ = copy.deepcopy(self.policy.actor).requires_grad_(False)
        self.critic_targ = copy.deepcopy(self.policy.critic).requires_grad_(False)
        # fused: one kernel per step instead of a Python loop over parameters.
        self.opt_actor = torch.optim.Adam(self.actor.parameters(), lr=cfg.lr_actor, fused=True)
        self.opt_critic = torch.optim.Adam(self.critic.parameters(), lr=cfg.lr_critic, fused=True)
        self.clip_low = -reward_max / (1.0 - cfg.gamma)
        self.ensemble = cfg.critic == "ensemble"
        self.rng = np.random.default_rng(seed)
        # On the CPU whatever the device: the same draws everywhere (worker.core.device).
        self.generator = torch.Generator().manual_seed(seed)
        # The UCB term needs sigma of the online critic inside the loss (eq. 11).
        self.online_samples = cfg.mc_samples if cfg.ucb_rho > 0 else 1
        #: ``cfg.learner_precision`` resolved on this machine ('auto' -> float32 or bfloat16).
        self.precision = resolve(cfg.learner_precision, self.device)

    @property
    def actor(self) -> nn.Module:
        return self.policy.actor

    def autocast(self) -> contextlib.AbstractContextManager[None]:
        """The update's forward region on the learner's device (:mod:`worker.core.precision`)."""
        return learner_autocast(self.precision, self.device.type)

    @property
    def critic(self) -> Critic:
        return self.policy.critic

    # --- the replay batches of a burst ---------------------------------------------
    def batches(self, buffer: HERBuffer, updates: int) -> Iterator[Batch]:
        """The ``updates`` batches of one update burst, each with its TD targets.

        The target networks and the normalisers are constant during a burst (the Polyak
        average runs after it, new episodes arrive before it), so the targets of eq. 3 / 7
        for several updates are computed in one forward pass of up to ``TARGET_ROWS`` rows
        instead of one small pass per update: the same targets (to float rounding), with the
        per-call overhead of a 256-row pass paid once per group. The ensemble gets M
        independent batches per update. Transitions are i.i.d. uniform draws from the
        buffer, so one draw of ``k * M * B`` rows is distributed exactly like ``k * M``
        draws of B.
        """
        p = self.policy
        n = self.cfg.ensemble_size if self.ensemble else 1
        size = self.cfg.batch_size
        group = max(1, TARGET_ROWS // (n * size))
        done = 0
        while done < updates:
            k = min(group, updates - done)
            raw = buffer.sample(n * k * size, self.rng)  # rows ordered [n, k, B]
            dev = self.device
            x = p.inputs(raw["o"], raw["g"]).to(dev).view(n, k, size, -1)
            u = torch.from_numpy(raw["u"]).to(dev).view(n, k, size, -1)
            x2 = p.inputs(raw["o2"], raw["g"]).to(dev).view(n, k * size, -1)
            r = torch.from_numpy(raw["r"]).to(dev).view(n, k * size)
            with self.autocast():
                y = self.td_target(r, x2, networks=k).view(n, k, size)
            for i in range(k):
                yield Batch(x=x[:, i], u=u[:, i], y=y[:, i])
            done += k

    def td_target(self, r: torch.Tensor, x2: torch.Tensor, networks: int = 1) -> torch.Tensor:
        """``y = clip(r + gamma * E[Q'(s', pi'(s'))])`` (eqs. 3 and 7), shape like ``r``.

        Dropout critics estimate eq. 7's MC mean with ``target_samples`` sampled target
        networks theta' ~ q(theta') (masks per unit), ``networks`` independent sets of
        them for as many consecutive equal blocks of rows: :meth:`batches` passes one
        block per update's batch, so every update regresses on targets from its own
        sampled target networks. Each row's target is an unbiased estimate of eq. 7 either
        way and the critic's loss gradient is linear in y, so its expectation is that of
        eq. 7 exactly; the rows of a batch share their target noise. ``learner_masks='row'``
        draws a mask per row instead (``B * units`` random masks per update, the same
        expectation, noise that averages over the batch).
        """
        with torch.no_grad():
            a2 = self.actor_targ(x2)
            xa2 = torch.cat([x2, a2], -1)
            if self.ensemble:
                q2 = self.critic_targ(xa2)  # [M, B]: member m's target on its batch
            else:
                s = self.cfg.target_samples
                rows = xa2.shape[1] if self.cfg.learner_masks == "row" else networks
                noise = self.critic_targ.sample_noise(s, rows, self.generator)
                q2 = self.critic_targ(xa2[0], samples=s, noise=noise)
                q2 = q2.mean(0, keepdim=True)  # [1, B] MC mean of eq. 7
            return torch.clamp(r + self.cfg.gamma * q2, self.clip_low, 0.0)

    def critic_prediction(self, xa: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The term subtracted in the TD error and sigma if it was computed.

        ``E[Q] + rho * sigma`` (eq. 11) for dropout critics with ``ucb_rho > 0``;
        one pass otherwise; ``[M, B]`` member predictions for the ensemble.
        """
        if self.ensemble:
            return self.critic(xa), None
        if self.online_samples == 1:
            return self.critic(xa[0], generator=self.generator), None
        # sigma is a small difference of large values: always float32 (worker.core.precision).
        q = full_precision(
            self.critic, xa[0], samples=self.online_samples, generator=self.generator
        )
        mean, var = predictive(q)
        sigma = torch.sqrt(var + 1e-12)  # eps keeps d sigma / d var finite at 0
        return (mean + self.cfg.ucb_rho * sigma)[None], sigma

    def actor_q(self, xa: torch.Tensor) -> torch.Tensor:
        """What the actor maximises: the predictive mean (eqs. 5, 8) or a sample of it.

        ``actor_q='sample'``: one sampled dropout network, or one ensemble member drawn
        uniformly; either's gradient is an unbiased estimate of the mean's.
        ``'mean'``: ``mc_samples`` sampled networks or all M members. A sampled dropout
        network theta ~ q(theta) is one set of masks per unit shared by the batch's rows
        (``shared_masks``, eqs. 5/6 as written): each row's Q has the same distribution as
        with per-row masks, and the per-row random draws are skipped; ``learner_masks='row'``
        draws them (a mask per row, the gradient's noise averaging over the batch).
        """
        if self.ensemble:
            if self.cfg.actor_q == "sample":
                m = int(self.rng.integers(self.cfg.ensemble_size))
                return self.critic.forward_member(xa, m)  # type: ignore[attr-defined]
            return self.critic(xa).mean(0, keepdim=True)
        samples = (
            self.cfg.mc_samples if self.cfg.actor_q == "mean" and self.critic.stochastic else 1
        )
        shared = self.cfg.learner_masks == "network"
        q = self.critic(xa, samples=samples, generator=self.generator, shared_masks=shared)
        return q.mean(0, keepdim=True)

    def update(self, b: Batch) -> dict[str, float]:
        """One critic step and one actor step on a batch from :meth:`batches`.

        The forward passes run under :func:`learner_autocast` (:attr:`precision`);
        the networks' outputs, the losses and the optimisers are float32 either way.
        """
        with self.autocast():
            pred, _ = self.critic_prediction(torch.cat([b.x, b.u], -1))
        per_member = (pred - b.y).pow(2).mean(-1)  # [M] or [1]
        critic_loss = per_member.sum() + self.critic.regularisation()
        self.opt_critic.zero_grad(set_to_none=True)
        critic_loss.backward()
        self.opt_critic.step()

        # Actor: maximise the predictive mean on the first batch; the critic is
        # frozen so its weight gradients are not computed for nothing.
        x = b.x[0]
        self.critic.requires_grad_(False)
        with self.autocast():
            a = self.actor(x)
            q = self.actor_q(torch.cat([x, a], -1))
        actor_loss = -q.mean()
        actor_loss = actor_loss + self.cfg.action_l2 * a.pow(2).mean()
        self.opt_actor.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.opt_actor.step()
        self.critic.requires_grad_(True)
        return {
            "critic_loss": per_member.detach().mean().item(),
            "actor_loss": actor_loss.detach().item(),
            "q_mean": pred.detach().mean().item(),
        }

    @torch.no_grad()
    def update_targets(self) -> None:
        """Polyak averaging ``theta' <- (1 - tau) theta' + tau theta``."""
        tau = self.cfg.tau
        for targ, src in ((self.actor_targ, self.actor), (self.critic_targ, self.critic)):
            for pt, p in zip(targ.parameters(), src.parameters(), strict=True):
                pt.lerp_(p, tau)

    def batch_sigma(self, buffer: HERBuffer) -> float | None:
        """Mean predictive sigma on a fresh replay batch (a per-cycle metric).

        The ``mc_samples`` passes are sampled networks shared by the rows (as for candidate
        scoring), so the metric costs no per-row mask draws.
        """
        if self.cfg.critic == "nn":
            return None
        s = buffer.sample(self.cfg.batch_size, self.rng)
        xa = torch.cat([self.policy.inputs(s["o"], s["g"]), torch.from_numpy(s["u"])], -1)
        xa = xa.to(self.device)
        # samples=None: mc_samples passes for dropout critics, the M members for the ensemble
        sigma = self.critic.sigma(xa, generator=self.generator, shared_masks=True)
        return float(sigma.mean())

    # --- checkpointing ---------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        return {
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "actor_targ": self.actor_targ.state_dict(),
            "critic_targ": self.critic_targ.state_dict(),
            "opt_actor": self.opt_actor.state_dict(),
            "opt_critic": self.opt_critic.state_dict(),
            "o_norm": self.policy.o_norm.state_dict(),
            "g_norm": self.policy.g_norm.state_dict(),
            "rng": self.rng.bit_generator.state,
            "generator": self.generator.get_state(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.actor.load_state_dict(state["actor"])
        self.critic.load_state_dict(state["critic"])
        self.actor_targ.load_state_dict(state["actor_targ"])
        self.critic_targ.load_state_dict(state["critic_targ"])
        self.opt_actor.load_state_dict(state["opt_actor"])
        self.opt_critic.load_state_dict(state["opt_critic"])
        self.policy.o_norm.load_state_dict(state["o_norm"])
        self.policy.g_norm.load_state_dict(state["g_norm"])
        self.rng.bit_generator.state = state["rng"]
        self.generator.set_state(state["generator"])
