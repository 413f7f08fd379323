"""The training loop: DDPG+HER with a Bayesian critic and uncertainty-based goals.

One *cycle* is ``episodes_per_cycle`` rollouts followed by ``updates_per_cycle``
gradient steps and one Polyak update. With ``pipeline`` on (the default) the
learner's burst for cycle c runs in this process while the collector process
(``worker.core.collector``) rolls out cycle c + 1 with a copy of the policy taken
before that burst, so the simulator and the learner use both cores. The copy,
the collector's own random generators and the fixed hand-over point per cycle
keep runs bit-for-bit deterministic regardless of timing; ``pipeline=False``
runs the same collector inline, collect then learn.

At every training episode's reset the collector scores ``n_candidates`` goals
by the critic's predictive sigma and picks one with ``goal_selection``
(paper IV-A); evaluation episodes use the environment's own uniform goals.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from worker.contract.config import TrainConfig
from worker.core.checkpoint import load_checkpoint, save_checkpoint
from worker.core.collector import Collected, task_dims
from worker.core.ddpg import DDPG
from worker.core.envs import Task, make_task
from worker.core.pipeline import make_collector
from worker.core.precision import flush_denormals
from worker.core.processes import keep_freed_memory, learner_threads
from worker.core.recording import Recorder
from worker.core.replay import HERBuffer
from worker.core.reporting import NullReporter, Reporter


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


def _horizon_reward_max(cfg: TrainConfig) -> float:
    """Largest per-step penalty: 1 for the Fetch tasks, alpha1 + alpha2 for eq. 10."""
    return cfg.alpha1 + cfg.alpha2 if cfg.has_obstacle else 1.0


class Trainer:
    def __init__(self, cfg: TrainConfig, out: Path, reporter: Reporter) -> None:
        self.cfg = cfg
        self.out = out
        self.reporter = reporter
        # Start the collector first: its process builds its environments while
        # this one builds the networks.
        self.collector = make_collector(cfg)
        self.task: Task = make_task(cfg)  # for the reward and shapes; never stepped here
        self.dims = task_dims(self.task)
        torch.manual_seed(cfg.seed)  # network initialisation
        self.agent = DDPG(cfg, self.dims, _horizon_reward_max(cfg), seed=cfg.seed)
        self.buffer = HERBuffer(
            cfg.buffer_size,
            self.task.max_steps,
            self.dims.obs,
            self.dims.goal,
            self.dims.act,
            cfg.her_k,
            self.task.reward,
        )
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
        self.recorder: Recorder | None = None
        self.elapsed_before = 0.0
        self.t0 = time.perf_counter()

    # --- time -------------------------------------------------------------------
    def wall_time(self) -> float:
        return self.elapsed_before + time.perf_counter() - self.t0

    # --- learning (main thread) ---------------------------------------------------------
    def learn(self) -> dict[str, float | None]:
        if self.cfg.updates_per_cycle == 0:
            return self.last_update
        losses = []
        with flush_denormals():
            for batch in self.agent.batches(self.buffer, self.cfg.updates_per_cycle):
                losses.append(self.agent.update(batch))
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
        rec = self.recorder
        for (ep, record), goals in zip(got.episodes, got.goal_traces, strict=True):
            self.buffer.store(ep)
            self.agent.policy.o_norm.update(ep.obs)
            self.agent.policy.g_norm.update(np.concatenate([ep.g, ep.ag]))
            self.episodes += 1
            self.env_steps = record["env_steps"]
            record.update(self.last_update)
            record["dropout_rates"] = rates
            record["wall_time"] = self.wall_time()
            self.reporter.episode(record)
            if rec is not None:
                rec.training_episode(record, ep, goals)
        for grid in got.grids:
            self.reporter.grid(grid)
            if rec is not None:
                rec.grid(grid)
        if rec is not None:
            for trace in got.eval_traces:
                rec.evaluation_episode(trace)
        for ev in got.evaluations:
            self.epoch = ev["epoch"] + 1
            self.last_test_success = ev["test_success"]
            self.reporter.evaluation(ev)
            if rec is not None:
                rec.evaluation(ev)

    def start_recording(self, name: str) -> None:
        """Record to ``out/recording.rrd`` (continuing it when resumed), if the config says so."""
        if self.cfg.record != "off":
            self.recorder = Recorder(self.cfg, self.out, name, resume_episode=self.episodes)

    def checkpoint(self) -> None:
        state = {
            "config": self.cfg.model_dump(mode="json"),
            "agent": self.agent.state_dict(),
            "buffer": self.buffer.state_dict(),
            "collector": self.collector.state_dict(),
            "episodes": self.episodes,
            "env_steps": self.env_steps,
            "epoch": self.epoch,
            "last_update": self.last_update,
            "last_test_success": self.last_test_success,
            "wall_time": self.wall_time(),
        }
        if self.recorder is not None:
            # Before the checkpoint: the service keeps the recording that matches each one.
            self.reporter.recording(self.recorder.checkpoint(self.episodes), self.episodes)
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
        self.collector.load_state_dict(state["collector"])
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
        uninterrupted run would have. A stop (cancellation, SIGTERM) is only acted on
        at that point too: the cycle in flight and the burst before it complete, the
        checkpoint is taken there, so a stopped and resumed run equals an
        uninterrupted one. A stop costs at most one cycle's collection and burst.
        """
        cfg = self.cfg
        stopped = False
        next_ckpt = (self.episodes // cfg.checkpoint_every + 1) * cfg.checkpoint_every
        got: Collected | None = None
        if not resumed:
            got = self._collect()  # the first cycle has nothing to learn from yet
        elif self.env_steps >= cfg.steps:
            return self._result(stopped=False)
        while True:
            if got is not None:
                self.absorb(got)
                stopped = got.stopped or self.reporter.should_stop()
                done = stopped or self.env_steps >= cfg.steps
                if self.episodes >= next_ckpt or done:
                    self.checkpoint()
                    next_ckpt = (self.episodes // cfg.checkpoint_every + 1) * cfg.checkpoint_every
                if done:
                    break
            if cfg.pipeline:
                self._submit()
                self.last_update = self.learn()  # while the collector steps MuJoCo
                got = self.collector.result()
            else:
                self.last_update = self.learn()
                got = self._collect()
        return self._result(stopped)

    def _submit(self) -> None:
        self.collector.submit(self.agent.policy.export_state(), self.episodes, self.env_steps)

    def _collect(self) -> Collected:
        self._submit()
        return self.collector.result()

    def _result(self, stopped: bool) -> TrainResult:
        return TrainResult(
            episodes=self.episodes,
            env_steps=self.env_steps,
            stopped=stopped,
            wall_time=self.wall_time(),
            final_test_success=self.last_test_success,
        )

    def close(self) -> None:
        if self.recorder is not None:
            self.recorder.close()
        self.collector.close()
        self.task.close()


def train(
    cfg: TrainConfig,
    out: Path,
    reporter: Reporter | None = None,
    resume: Path | None = None,
    recording_id: str | None = None,
) -> TrainResult:
    """Train one run into the folder ``out``; see the module docstring.

    ``resume`` is a checkpoint written by an earlier call with the same config;
    training continues exactly where it stopped and re-emits the records from
    that point on. ``recording_id`` names the Rerun recording (``cfg.record``; default:
    the folder's name).
    """
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps(cfg.model_dump(mode="json"), indent=2) + "\n")
    reporter = reporter if reporter is not None else NullReporter()
    keep_freed_memory()  # the learner's process (worker.core.processes)
    with learner_threads(cfg.torch_threads):
        trainer = Trainer(cfg, out, reporter)
        try:
            if resume is not None:
                trainer.restore(resume)
            trainer.start_recording(recording_id or out.name)
            return trainer.run(resumed=resume is not None)
        finally:
            trainer.close()
