"""The training loop: DDPG+HER with a Bayesian critic and uncertainty-based goals.

One *cycle* is ``episodes_per_cycle`` rollouts followed by ``updates_per_cycle``
gradient steps and one Polyak update. With ``pipeline`` on (the default) the
learner's burst for cycle c runs on the main thread while a collector thread
rolls out cycle c + 1 with a snapshot of the policy taken before that burst,
so the simulator and the learner use both cores. The snapshot, the collector's
own random generators and the fixed join point per cycle keep runs
bit-for-bit deterministic regardless of thread timing.

At every training episode's reset the collector scores ``n_candidates`` goals
by the critic's predictive sigma and picks one with ``goal_selection``
(paper IV-A); evaluation episodes use the environment's own uniform goals.
"""

from __future__ import annotations

import json
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from worker.checkpoint import load_checkpoint, save_checkpoint
from worker.config import UNCERTAIN_CRITICS, TrainConfig
from worker.ddpg import DDPG, Dims, Policy
from worker.envs import Task, make_task
from worker.goal_selection import score_summary, select_goal
from worker.grids import uncertainty_grid
from worker.replay import Episode, HERBuffer
from worker.reporting import NullReporter, Record, Reporter

EVAL_SEED_OFFSET = 1_000_003


class CheckpointMismatch(ValueError):
    """A checkpoint was written for another config than the one resuming it."""


class TrainingDiverged(RuntimeError):
    """A loss became NaN or infinite; the last good checkpoint is kept."""


@dataclass
class TrainResult:
    episodes: int
    env_steps: int
    stopped: bool
    wall_time: float
    final_test_success: float | None


@dataclass
class Collected:
    """What one collection step produced, reported by the main thread in order."""

    episodes: list[tuple[Episode, Record]] = field(default_factory=list)
    evaluations: list[Record] = field(default_factory=list)
    grids: list[Record] = field(default_factory=list)
    stopped: bool = False


def _horizon_reward_max(cfg: TrainConfig) -> float:
    """Largest per-step penalty: 1 for the Fetch tasks, alpha1 + alpha2 for eq. 10."""
    return cfg.alpha1 + cfg.alpha2 if cfg.has_obstacle else 1.0


class Trainer:
    def __init__(self, cfg: TrainConfig, out: Path, reporter: Reporter) -> None:
        self.cfg = cfg
        self.out = out
        self.reporter = reporter
        self.task: Task = make_task(cfg)
        self.eval_task: Task = make_task(cfg)
        obs, _ = self.task.env.reset(seed=cfg.seed)
        self.eval_task.env.reset(seed=cfg.seed + EVAL_SEED_OFFSET)
        self.dims = Dims(
            obs=obs["observation"].shape[0],
            goal=obs["desired_goal"].shape[0],
            act=self.task.env.action_space.shape[0],
        )
        torch.manual_seed(cfg.seed)  # network initialisation
        self.agent = DDPG(cfg, self.dims, _horizon_reward_max(cfg), seed=cfg.seed)
        self.snapshot = Policy(cfg, self.dims)
        self.buffer = HERBuffer(
            cfg.buffer_size,
            self.task.max_steps,
            self.dims.obs,
            self.dims.goal,
            self.dims.act,
            cfg.her_k,
            self.task.reward,
        )
        self.collect_rng = np.random.default_rng([cfg.seed, 1])
        self.collect_gen = torch.Generator().manual_seed(cfg.seed + 1)
        self.episodes = 0
        self.env_steps = 0
        self.epoch = 0
        self.last_update: dict[str, float | None] = {
            "critic_loss": None,
            "actor_loss": None,
            "q_mean": None,
            "sigma_mean": None,
        }
        self.last_test_success: float | None = None
        self.elapsed_before = 0.0
        self.t0 = time.perf_counter()
        self.uncertain = cfg.critic in UNCERTAIN_CRITICS

    # --- time -------------------------------------------------------------------
    def wall_time(self) -> float:
        return self.elapsed_before + time.perf_counter() - self.t0

    # --- rollouts (collector thread) -------------------------------------------------
    def _rollout(
        self, task: Task, obs: dict[str, np.ndarray], explore: bool
    ) -> tuple[Episode, dict]:
        T, d = task.max_steps, self.dims
        o = np.empty((T + 1, d.obs), np.float32)
        ag = np.empty((T + 1, d.goal), np.float32)
        u = np.empty((T, d.act), np.float32)
        collision = np.zeros(T, bool)
        g = obs["desired_goal"].astype(np.float32)
        o[0], ag[0] = obs["observation"], obs["achieved_goal"]
        ret = 0.0
        info: dict[str, Any] = {}
        rng = self.collect_rng if explore else None
        for t in range(T):
            u[t] = self.snapshot.act(o[t], g, rng)
            obs, r, _, _, info = task.env.step(u[t])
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
        """Reset, choose the goal from the candidates (IV-A), roll out; returns steps."""
        cfg, task = self.cfg, self.task
        obs, _ = task.env.reset()
        o0 = obs["observation"]
        initial = obs["achieved_goal"].astype(np.float64)
        scores_rec: dict[str, float | None] = dict.fromkeys(
            ("score_mean", "score_std", "score_min", "score_max", "score_chosen")
        )
        if self.uncertain:
            candidates = task.sample_goals(cfg.n_candidates, self.collect_rng)
            scores = self.snapshot.goal_uncertainty(o0, candidates, self.collect_gen)
            chosen = select_goal(scores, cfg.goal_selection, self.collect_rng)
            scores_rec = score_summary(scores, chosen)
            obs = task.set_goal(candidates[chosen])
        goal = obs["desired_goal"].astype(np.float64)
        if self.uncertain and self._grid_due(index):
            out.grids.append(
                uncertainty_grid(
                    self.snapshot, task, cfg, o0, initial, goal, index, self.collect_gen
                )
            )
        ep, summary = self._rollout(task, obs, explore=True)
        record: Record = {
            "episode": index,
            "success": summary["success"],
            "return": summary["return"],
            "collisions": summary["collisions"],
            "initial_pos": initial.tolist(),
            "goal": goal.tolist(),
            **scores_rec,
        }
        out.episodes.append((ep, record))
        return task.max_steps

    def _grid_due(self, index: int) -> bool:
        if self.cfg.planar:
            return True
        return self.cfg.grid_every > 0 and index % self.cfg.grid_every == 0

    def _evaluate(self, episodes_done: int, env_steps: int) -> Record:
        """``eval_episodes`` deterministic episodes on the environment's uniform goals."""
        succ, safe, rets = [], [], []
        for _ in range(self.cfg.eval_episodes):
            obs, _ = self.eval_task.env.reset()
            _, s = self._rollout(self.eval_task, obs, explore=False)
            succ.append(s["success"])
            rets.append(s["return"])
            if s["safe_success"] is not None:
                safe.append(s["safe_success"])
        return {
            "epoch": episodes_done // self.cfg.eval_every - 1,
            "episode": episodes_done,
            "env_steps": env_steps,
            "test_success": float(np.mean(succ)),
            "safe_success": float(np.mean(safe)) if self.cfg.has_obstacle else None,
            "test_return": float(np.mean(rets)),
        }

    def collect(self) -> Collected:
        """One cycle of training episodes (plus the evaluations that fall due)."""
        out = Collected()
        episodes, steps = self.episodes, self.env_steps
        for _ in range(self.cfg.episodes_per_cycle):
            if steps >= self.cfg.steps:
                break
            if self.reporter.should_stop():
                out.stopped = True
                break
            steps += self._training_episode(episodes, out)
            out.episodes[-1][1]["env_steps"] = steps
            episodes += 1
            if episodes % self.cfg.eval_every == 0:
                out.evaluations.append(self._evaluate(episodes, steps))
        return out

    # --- learning (main thread) ---------------------------------------------------------
    def learn(self) -> dict[str, float | None]:
        if self.cfg.updates_per_cycle == 0:
            return self.last_update
        losses = [self.agent.update(self.buffer) for _ in range(self.cfg.updates_per_cycle)]
        self.agent.update_targets()
        metrics: dict[str, float | None] = {
            k: float(np.mean([m[k] for m in losses])) for k in losses[0]
        }
        metrics["sigma_mean"] = self.agent.batch_sigma(self.buffer)
        for k, v in metrics.items():
            if v is not None and not np.isfinite(v):
                raise TrainingDiverged(
                    f"{k} became {v} after {self.episodes} episodes; "
                    f"the last good checkpoint is {self.out / 'checkpoint.pt'}"
                )
        return metrics

    # --- bookkeeping (main thread) -------------------------------------------------------
    def absorb(self, got: Collected) -> None:
        """Store the collected episodes, then report them in order."""
        rates = self.agent.critic.dropout_rates()
        for ep, record in got.episodes:
            self.buffer.store(ep)
            self.agent.policy.o_norm.update(ep.obs)
            self.agent.policy.g_norm.update(np.concatenate([ep.g, ep.ag]))
            self.episodes += 1
            self.env_steps = record["env_steps"]
            record.update(self.last_update)
            record["dropout_rates"] = rates
            record["wall_time"] = self.wall_time()
            self.reporter.episode(record)
        for grid in got.grids:
            self.reporter.grid(grid)
        for ev in got.evaluations:
            self.epoch = ev["epoch"] + 1
            self.last_test_success = ev["test_success"]
            self.reporter.evaluation(ev)

    def checkpoint(self) -> None:
        state = {
            "config": self.cfg.model_dump(mode="json"),
            "agent": self.agent.state_dict(),
            "buffer": self.buffer.state_dict(),
            "collect_rng": self.collect_rng.bit_generator.state,
            "collect_gen": self.collect_gen.get_state(),
            "env_rng": self.task.env.unwrapped.np_random.bit_generator.state,
            "eval_env_rng": self.eval_task.env.unwrapped.np_random.bit_generator.state,
            "episodes": self.episodes,
            "env_steps": self.env_steps,
            "epoch": self.epoch,
            "last_update": self.last_update,
            "last_test_success": self.last_test_success,
            "wall_time": self.wall_time(),
        }
        path = save_checkpoint(state, self.out / "checkpoint.pt")
        self.reporter.checkpoint(path, self.episodes)

    def restore(self, path: Path) -> None:
        state = load_checkpoint(path)
        # Only the budget may change: resuming with more steps extends a finished run.
        mine = {**self.cfg.model_dump(mode="json"), "steps": None}
        if {**state["config"], "steps": None} != mine:
            changed = sorted(k for k in mine if state["config"].get(k) != mine[k])
            raise CheckpointMismatch(
                f"checkpoint {path} was written for a different config (changed: "
                f"{', '.join(changed)}); only steps may change on resume"
            )
        self.agent.load_state_dict(state["agent"])
        self.buffer.load_state_dict(state["buffer"])
        self.collect_rng.bit_generator.state = state["collect_rng"]
        self.collect_gen.set_state(state["collect_gen"])
        self.task.env.unwrapped.np_random.bit_generator.state = state["env_rng"]
        self.eval_task.env.unwrapped.np_random.bit_generator.state = state["eval_env_rng"]
        self.episodes = state["episodes"]
        self.env_steps = state["env_steps"]
        self.epoch = state["epoch"]
        self.last_update = state["last_update"]
        self.last_test_success = state["last_test_success"]
        self.elapsed_before = state["wall_time"]
        self.t0 = time.perf_counter()

    # --- the loop ---------------------------------------------------------------------------
    def run(self, resumed: bool = False) -> TrainResult:
        """Alternate collection and learning until the step budget is spent.

        A checkpoint is taken right after a cycle's episodes are stored, so a
        resumed run continues with that cycle's update burst, exactly as the
        uninterrupted run would have.
        """
        cfg = self.cfg
        stopped = False
        next_ckpt = (self.episodes // cfg.checkpoint_every + 1) * cfg.checkpoint_every
        got: Collected | None = None
        if not resumed:
            self.snapshot.copy_from(self.agent.policy)
            got = self.collect()  # the first cycle has nothing to learn from yet
        elif self.env_steps >= cfg.steps:
            return self._result(stopped=False)
        with ThreadPoolExecutor(max_workers=1, thread_name_prefix="collector") as pool:
            while True:
                if got is not None:
                    self.absorb(got)
                    stopped = got.stopped
                    done = stopped or self.env_steps >= cfg.steps
                    if self.episodes >= next_ckpt or done:
                        self.checkpoint()
                        next_ckpt = (
                            self.episodes // cfg.checkpoint_every + 1
                        ) * cfg.checkpoint_every
                    if done:
                        break
                if cfg.pipeline:
                    self.snapshot.copy_from(self.agent.policy)
                    future = pool.submit(self.collect)
                    try:
                        self.last_update = self.learn()
                    finally:
                        got = future.result()
                else:
                    self.last_update = self.learn()
                    self.snapshot.copy_from(self.agent.policy)
                    got = self.collect()
        return self._result(stopped)

    def _result(self, stopped: bool) -> TrainResult:
        return TrainResult(
            episodes=self.episodes,
            env_steps=self.env_steps,
            stopped=stopped,
            wall_time=self.wall_time(),
            final_test_success=self.last_test_success,
        )

    def close(self) -> None:
        self.task.env.close()
        self.eval_task.env.close()


def train(
    cfg: TrainConfig,
    out: Path,
    reporter: Reporter | None = None,
    resume: Path | None = None,
    progress: bool = False,
) -> TrainResult:
    """Train one run into the folder ``out``; see the module docstring.

    ``resume`` is a checkpoint written by an earlier call with the same config;
    training continues exactly where it stopped and re-emits the records from
    that point on. ``progress`` shows a terminal progress bar.
    """
    torch.set_num_threads(cfg.torch_threads)
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps(cfg.model_dump(mode="json"), indent=2) + "\n")
    reporter = reporter if reporter is not None else NullReporter()
    if progress:
        from worker.progress import ProgressReporter

        reporter = ProgressReporter(reporter, cfg.steps)
    trainer = Trainer(cfg, out, reporter)
    try:
        if resume is not None:
            trainer.restore(resume)
        if progress:
            reporter.start(trainer.env_steps)  # type: ignore[attr-defined]
        return trainer.run(resumed=resume is not None)
    finally:
        trainer.close()
        if progress:
            reporter.close()  # type: ignore[attr-defined]
