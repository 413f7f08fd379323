"""Rollouts: training episodes with uncertainty-based goals, evaluation, grids.

The :class:`Collector` owns everything a rollout touches: the training and
evaluation environments, a snapshot of the policy and its own random
generators. The learner never shares mutable state with it: each cycle the
trainer hands it a copy of the policy's weights and gets back whole episodes.

That makes two interchangeable drivers possible:

- :class:`InlineCollector` runs the collector in the trainer's process
  (``pipeline=False``): collect, then learn, one after the other.
- :class:`ProcessCollector` runs it in a child process (``pipeline=True``), so
  MuJoCo steps on one core while the learner's update burst runs on the other.
  A process and not a thread: both sides are Python-heavy, and two threads
  fighting over the GIL were measured slower than no overlap at all.

Both give bit-identical results for the same seed because the collector only
ever sees the weights it was handed and its own generators.

Evaluation epochs are spread over the cycles that follow them. The epoch due after
training episode k measures the policy that collected episode k (a snapshot of its
actor and normalisers is kept), on the evaluation environment's own uniform goals, so
its result is exactly what running all ``eval_episodes`` at once would give; only the
record arrives a few cycles later. Running them at once made every ``eval_every``-th
cycle's collection ``eval_episodes`` episodes longer than the learner's burst that it
overlaps (measured: 20 waits of ~330 ms, 7 s of a 48 s ``reach``/``nn`` run); spread,
each cycle carries ``eval_episodes * episodes_per_cycle / eval_every`` of them (2 by
default). The last cycle of a run finishes every pending epoch, and a checkpoint
carries the pending ones, so a resumed run reports them too. A stopped (cancelled) run
leaves them pending in its last checkpoint: a retry reports them.
"""

from __future__ import annotations

import contextlib
import ctypes
import math
import multiprocessing as mp
import os
import signal
import traceback
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from typing import Any

import numpy as np
import torch

from worker.contract.config import UNCERTAIN_CRITICS, TrainConfig
from worker.core.ddpg import Dims, Policy
from worker.core.envs import Task, make_task
from worker.core.goal_selection import score_summary, select_goal
from worker.core.grids import uncertainty_grid
from worker.core.processes import collector_process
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
    return Dims(
        obs=space["observation"].shape[0],
        goal=space["desired_goal"].shape[0],
        act=task.env.action_space.shape[0],
    )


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

        ``stop`` (an object with ``is_set()``) is checked before every episode,
        so cancellation takes effect within one episode.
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
            _, s = self._rollout(self.eval_task, obs, explore=False, policy=self.eval_policy)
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


class _Flag:
    """A plain stop flag with the ``is_set`` interface of ``multiprocessing.Event``."""

    def __init__(self) -> None:
        self._set = False

    def set(self) -> None:
        self._set = True

    def is_set(self) -> bool:
        return self._set


class InlineCollector:
    """Runs the collector in this process (``pipeline=False``)."""

    def __init__(self, cfg: TrainConfig) -> None:
        self.collector = Collector(cfg)
        self.stop = _Flag()
        self._pending: Collected | None = None

    def submit(self, policy: dict[str, Any], episodes: int, env_steps: int) -> None:
        self.collector.load_policy(policy)
        self._pending = self.collector.collect(episodes, env_steps, self.stop)

    def result(self) -> Collected:
        assert self._pending is not None, "result() without submit()"
        got, self._pending = self._pending, None
        return got

    def state_dict(self) -> dict[str, Any]:
        return self.collector.state_dict()

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.collector.load_state_dict(state)

    def close(self) -> None:
        self.collector.close()


def _die_with_parent(parent_pid: int) -> None:
    """Ask Linux to SIGKILL this process when its parent dies (a SIGKILLed worker)."""
    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    if os.getppid() != parent_pid:  # the parent died before prctl took effect
        os._exit(1)


def _serve(
    cfg_json: dict[str, Any], conn: Connection, parent_end: Connection, stop: Any, parent_pid: int
) -> None:
    """The child process: answer requests until ``close`` or the parent goes away."""
    # The fork copied the parent's end of the pipe; closing it here is what lets
    # recv() see EOF once the parent is gone.
    parent_end.close()
    _die_with_parent(parent_pid)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    collector_process()
    collector: Collector | None = None
    try:
        collector = Collector(TrainConfig(**cfg_json))
        conn.send(("ok", None))
        while True:
            try:
                op, arg = conn.recv()
            except EOFError:  # the parent died
                return
            if op == "close":
                return
            if op == "collect":
                policy, episodes, env_steps = arg
                collector.load_policy(policy)
                conn.send(("ok", collector.collect(episodes, env_steps, stop)))
            elif op == "state":
                conn.send(("ok", collector.state_dict()))
            elif op == "load_state":
                collector.load_state_dict(arg)
                conn.send(("ok", None))
    except Exception as exc:
        with contextlib.suppress(BrokenPipeError, OSError):
            summary = f"{type(exc).__name__}: {str(exc).strip()}"
            conn.send(("error", (summary, traceback.format_exc())))
    finally:
        if collector is not None:
            collector.close()


class CollectorDied(RuntimeError):
    """The collector process raised or exited."""


class ProcessCollector:
    """Runs the collector in a child process (``pipeline=True``).

    The child is forked: it starts in milliseconds with the learning core
    already imported, and unlike ``spawn``/``forkserver`` it never re-imports
    the user's ``__main__`` (a script calling ``train()`` at top level would
    otherwise start training again in the child). It runs only numpy, torch
    and MuJoCo code, none of which needs a lock that the parent's other
    threads (the worker runner's HTTP threads) could hold at fork time.
    """

    _context: Any = None

    def __init__(self, cfg: TrainConfig) -> None:
        ctx = self._get_context()
        self.stop = ctx.Event()
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(
            target=_serve,
            args=(cfg.model_dump(mode="json"), child, self._conn, self.stop, os.getpid()),
            name="ugarl-collector",
            daemon=True,
        )
        self._proc.start()
        child.close()
        self._busy = False
        self._starting = True  # the child's "environments built" answer is still to come

    @classmethod
    def _get_context(cls) -> Any:
        if cls._context is None:
            cls._context = mp.get_context("fork")
        return cls._context

    def _call_result(self) -> Any:
        try:
            status, payload = self._conn.recv()
        except (EOFError, OSError) as exc:
            raise CollectorDied(
                f"the collector process exited (exit code {self._proc.exitcode})"
            ) from exc
        if status == "error":
            summary, tb = payload
            raise CollectorDied(f"{summary} (in the collector process)\n{tb}")
        return payload

    def _started(self) -> None:
        """Wait, once, until the child has built its environments (or failed to).

        Not in ``__init__``: the child builds them while the learner builds its own task and
        networks, which in a fresh process includes torch's first optimizer (~1 s).
        """
        if self._starting:
            self._starting = False
            self._call_result()

    def _call(self, op: str, arg: Any = None) -> Any:
        self._started()
        self._conn.send((op, arg))
        return self._call_result()

    def submit(self, policy: dict[str, Any], episodes: int, env_steps: int) -> None:
        self._started()
        self._conn.send(("collect", (policy, episodes, env_steps)))
        self._busy = True

    def result(self) -> Collected:
        self._busy = False
        return self._call_result()

    def state_dict(self) -> dict[str, Any]:
        return self._call("state")

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self._call("load_state", state)

    def close(self) -> None:
        try:
            self._started()
            if self._busy:
                self.stop.set()
                self._call_result()
            self._conn.send(("close", None))
        except (BrokenPipeError, OSError, CollectorDied):
            pass
        self._proc.join(timeout=10)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join()
        self._conn.close()


def make_collector(cfg: TrainConfig) -> InlineCollector | ProcessCollector:
    return ProcessCollector(cfg) if cfg.pipeline else InlineCollector(cfg)
