"""Rollouts: training episodes with uncertainty-based goals, evaluation, grids.

The :class:`Collector` owns everything a rollout touches: the training and
evaluation environments, a snapshot of the policy and its own random
generators. The learner never shares mutable state with it: each cycle the
trainer hands it a copy of the policy's weights and gets back whole episodes.

That makes the two interchangeable drivers of ``worker.core.pipeline`` possible
(in this process, or in a child process next to the learner); both give
bit-identical results for the same seed because the collector only ever sees the
weights it was handed and its own generators.

Evaluation epochs are spread over the cycles that follow them. The epoch due after
training episode k measures the policy that collected episode k (a snapshot of its
actor and normalisers is kept), on the evaluation environment's own uniform goals, so
its result is exactly what running all ``eval_episodes`` at once would give; only the
record arrives a few cycles later. Running them at once would make every ``eval_every``-th
cycle's collection ``eval_episodes`` episodes longer than the learner's burst that it
overlaps, and the learner would wait; spread, each cycle carries
``eval_episodes * episodes_per_cycle / eval_every`` of them (2 by default). The last
cycle of a run finishes every pending epoch, and a checkpoint carries the pending ones,
so a resumed run reports them too. A stopped (cancelled) run leaves them pending in its
last checkpoint: a retry reports them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from worker.contract.config import UNCERTAIN_CRITICS, TrainConfig
from worker.core.ddpg import Dims, Policy
from worker.core.envs import Task, make_task
from worker.core.goal_selection import score_summary, select_goal
from worker.core.grids import uncertainty_grid
from worker.core.replay import Episode
from worker.core.reporting import Record

EVAL_SEED_OFFSET = 1_000_003
SCORE_KEYS = ("score_mean", "score_std", "score_min", "score_max", "score_chosen")


@dataclass
class Collected:
    """What one collection step produced; the trainer stores and reports it in order."""

    episodes: list[tuple[Episode, Record]] = field(default_factory=list)
    evaluations: list[Record] = field(default_factory=list)
    grids: list[Record] = field(default_factory=list)
    stopped: bool = False
    # For the Rerun recording (worker.core.recording), when the config records them:
    goal_traces: list[GoalTrace | None] = field(default_factory=list)  # one per episode
    eval_traces: list[EvalTrace] = field(default_factory=list)


@dataclass
class GoalTrace:
    """The candidate goals of one training episode's reset and their sigma (IV-A)."""

    candidates: np.ndarray  # [N, 3] float32
    sigma: np.ndarray  # [N] float32


@dataclass
class EvalTrace:
    """One evaluation episode's positions and contacts."""

    epoch: int
    episode: int  # training episodes before the epoch
    env_steps: int
    index: int  # within the epoch
    positions: np.ndarray  # [T + 1, 3 or 6]: gripper, then object when there is one
    collision: np.ndarray  # [T] bool
    goal: np.ndarray  # [3]


def positions(task: str, ep_obs: np.ndarray) -> np.ndarray:
    """Gripper (and object) positions from Fetch observations: ``obs[:, 0:3]`` is the
    gripper, ``obs[:, 3:6]`` the object on the object tasks."""
    return ep_obs[:, :6] if task in ("push", "slide", "pick_and_place") else ep_obs[:, :3]


#: The parts of an exported policy state that acting needs (no critic).
ACTING_STATE = ("actor", "o_norm", "g_norm")


@dataclass
class PendingEvaluation:
    """An evaluation epoch in progress: the policy it measures and its episodes so far."""

    policy: dict[str, Any]  # ACTING_STATE of the policy after training episode `episode`
    epoch: int
    episode: int
    env_steps: int
    success: list[float] = field(default_factory=list)
    safe_success: list[float] = field(default_factory=list)
    returns: list[float] = field(default_factory=list)

    def record(self, has_obstacle: bool) -> Record:
        return {
            "epoch": self.epoch,
            "episode": self.episode,
            "env_steps": self.env_steps,
            "test_success": float(np.mean(self.success)),
            "safe_success": float(np.mean(self.safe_success)) if has_obstacle else None,
            "test_return": float(np.mean(self.returns)),
        }


def eval_episodes_per_cycle(cfg: TrainConfig) -> int:
    """Evaluation episodes each cycle runs: enough that pending epochs never pile up."""
    return math.ceil(cfg.eval_episodes * cfg.episodes_per_cycle / cfg.eval_every)


def task_dims(task: Task) -> Dims:
    space = task.env.observation_space
    assert isinstance(space, gym.spaces.Dict), "goal envs observe a dict"
    obs, goal, act = (
        space["observation"].shape,
        space["desired_goal"].shape,
        task.env.action_space.shape,
    )
    assert obs is not None and goal is not None and act is not None, "Box spaces have shapes"
    return Dims(obs=obs[0], goal=goal[0], act=act[0])


class Collector:
    """Rolls out episodes with a policy snapshot; see the module docstring."""

    def __init__(self, cfg: TrainConfig) -> None:
        self.cfg = cfg
        self.task = make_task(cfg)
        self.eval_task = make_task(cfg)
        self.task.env.reset(seed=cfg.seed)
        self.eval_task.env.reset(seed=cfg.seed + EVAL_SEED_OFFSET)
        self.dims = task_dims(self.task)
        self.policy = Policy(cfg, self.dims)
        self.eval_policy = Policy(cfg, self.dims)
        self._eval_policy_epoch: int | None = None  # which pending epoch eval_policy holds
        self.pending: list[PendingEvaluation] = []
        self.eval_per_cycle = eval_episodes_per_cycle(cfg)
        self._policy_state: dict[str, Any] | None = None
        self.rng = np.random.default_rng([cfg.seed, 1])
        self.generator = torch.Generator().manual_seed(cfg.seed + 1)
        self.uncertain = cfg.critic in UNCERTAIN_CRITICS

    # --- one cycle -------------------------------------------------------------
    def collect(self, episodes: int, env_steps: int, stop: Any = None) -> Collected:
        """Up to ``episodes_per_cycle`` training episodes, then this cycle's share of the
        pending evaluation episodes (all of them once the step budget is spent).

        ``stop`` (an object with ``is_set()``) is checked before every episode, so
        closing a busy collector (the trainer failed) waits for one episode at most. A
        cancelled or signalled run does not set it: the trainer stops at the next cycle
        boundary (``worker.core.train.Trainer.run``), where a checkpoint resumes exactly.
        """
        cfg = self.cfg
        out = Collected()
        for _ in range(cfg.episodes_per_cycle):
            if env_steps >= cfg.steps:
                break
            if stop is not None and stop.is_set():
                out.stopped = True
                break
            env_steps += self._training_episode(episodes, out)
            out.episodes[-1][1]["env_steps"] = env_steps
            episodes += 1
            if episodes % cfg.eval_every == 0:
                self.pending.append(self._start_evaluation(episodes, env_steps))
        if not out.stopped:
            budget = None if env_steps >= cfg.steps else self.eval_per_cycle
            out.stopped = self._evaluate(budget, out, stop)
        return out

    def _rollout(
        self, task: Task, obs: dict[str, np.ndarray], explore: bool, policy: Policy | None = None
    ) -> tuple[Episode, dict[str, Any]]:
        T, d = task.max_steps, self.dims
        o = np.empty((T + 1, d.obs), np.float32)
        ag = np.empty((T + 1, d.goal), np.float32)
        u = np.empty((T, d.act), np.float32)
        collision = np.zeros(T, bool)
        g = obs["desired_goal"].astype(np.float32)
        o[0], ag[0] = obs["observation"], obs["achieved_goal"]
        ret = 0.0
        info: dict[str, Any] = {}
        rng = self.rng if explore else None
        step, act = task.env.step, (policy or self.policy).act
        for t in range(T):
            u[t] = act(o[t], g, rng)
            obs, r, _, _, info = step(u[t])
            o[t + 1], ag[t + 1] = obs["observation"], obs["achieved_goal"]
            collision[t] = bool(info.get("collision", False))
            ret += float(r)
        ep = Episode(
            obs=o, ag=ag, g=np.broadcast_to(g, (T, d.goal)).copy(), u=u, collision=collision
        )
        summary = {
            "success": float(info.get("is_success", 0.0)),
            "safe_success": float(info["is_safe_success"]) if "is_safe_success" in info else None,
            "return": ret,
            "collisions": int(collision.sum()),
        }
        return ep, summary

    def _training_episode(self, index: int, out: Collected) -> int:
        """Reset, choose the goal among the candidates (IV-A), roll out; returns steps."""
        cfg, task = self.cfg, self.task
        obs, _ = task.env.reset()
        o0 = obs["observation"]
        initial = obs["achieved_goal"].astype(np.float64)
        scores: dict[str, float | None] = dict.fromkeys(SCORE_KEYS)
        if self.uncertain:
            candidates = task.sample_goals(cfg.n_candidates, self.rng)
            sigma = self.policy.goal_uncertainty(o0, candidates, self.generator)
            chosen = select_goal(sigma, cfg.goal_selection, self.rng)
            scores = score_summary(sigma, chosen)
            obs = task.set_goal(candidates[chosen])
        trace = None
        if self.uncertain and self.cfg.record == "all":
            trace = GoalTrace(candidates.astype(np.float32), np.asarray(sigma, np.float32))
        out.goal_traces.append(trace)
        goal = obs["desired_goal"].astype(np.float64)
        if self.uncertain and self._grid_due(index):
            out.grids.append(
                uncertainty_grid(self.policy, task, cfg, o0, initial, goal, index, self.generator)
            )
        ep, summary = self._rollout(task, obs, explore=True)
        record: Record = {
            "episode": index,
            "success": summary["success"],
            "return": summary["return"],
            "collisions": summary["collisions"],
            "initial_pos": initial.tolist(),
            "goal": goal.tolist(),
            **scores,
        }
        out.episodes.append((ep, record))
        return task.max_steps

    def _grid_due(self, index: int) -> bool:
        if self.cfg.planar:
            return True
        return self.cfg.grid_every > 0 and index % self.cfg.grid_every == 0

    def _start_evaluation(self, episodes_done: int, env_steps: int) -> PendingEvaluation:
        assert self._policy_state is not None, "collect() before load_policy()"
        return PendingEvaluation(
            policy={k: self._policy_state[k] for k in ACTING_STATE},
            epoch=episodes_done // self.cfg.eval_every - 1,
            episode=episodes_done,
            env_steps=env_steps,
        )

    def _evaluate(self, budget: int | None, out: Collected, stop: Any) -> bool:
        """Up to ``budget`` (None: all) deterministic episodes of the pending epochs, oldest
        first, on the environment's uniform goals; returns whether ``stop`` cut it short."""
        while self.pending and (budget is None or budget > 0):
            if stop is not None and stop.is_set():
                return True
            ev = self.pending[0]
            if self._eval_policy_epoch != ev.epoch:
                self.eval_policy.load_state(ev.policy)
                self._eval_policy_epoch = ev.epoch
            obs, _ = self.eval_task.env.reset()
            ep, s = self._rollout(self.eval_task, obs, explore=False, policy=self.eval_policy)
            if self.cfg.record != "off":
                out.eval_traces.append(self._eval_trace(ev, ep))
            ev.success.append(s["success"])
            ev.returns.append(s["return"])
            if s["safe_success"] is not None:
                ev.safe_success.append(s["safe_success"])
            if len(ev.success) == self.cfg.eval_episodes:
                out.evaluations.append(ev.record(self.cfg.has_obstacle))
                self.pending.pop(0)
            if budget is not None:
                budget -= 1
        return False

    def _eval_trace(self, ev: PendingEvaluation, ep: Episode) -> EvalTrace:
        return EvalTrace(
            epoch=ev.epoch,
            episode=ev.episode,
            env_steps=ev.env_steps,
            index=len(ev.success),
            positions=positions(self.cfg.task, ep.obs),
            collision=ep.collision,
            goal=ep.g[0].astype(np.float64),
        )

    # --- state ------------------------------------------------------------------
    def load_policy(self, state: dict[str, Any]) -> None:
        self.policy.load_state(state)
        self._policy_state = state  # a fresh copy per cycle: evaluation snapshots keep parts

    def state_dict(self) -> dict[str, Any]:
        return {
            "pending_evaluations": [dict(vars(ev)) for ev in self.pending],
            "rng": self.rng.bit_generator.state,
            "generator": self.generator.get_state(),
            "env_rng": self.task.env.unwrapped.np_random.bit_generator.state,
            "eval_env_rng": self.eval_task.env.unwrapped.np_random.bit_generator.state,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.pending = [PendingEvaluation(**ev) for ev in state["pending_evaluations"]]
        self._eval_policy_epoch = None
        self.rng.bit_generator.state = state["rng"]
        self.generator.set_state(state["generator"])
        self.task.env.unwrapped.np_random.bit_generator.state = state["env_rng"]
        self.eval_task.env.unwrapped.np_random.bit_generator.state = state["eval_env_rng"]

    def close(self) -> None:
        self.task.close()
        self.eval_task.close()
