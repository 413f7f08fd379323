"""How far a bfloat16 update is from the float32 one, on a trained run's own replay data.

    python bench/bench_precision.py CHECKPOINT [--batches 40]

Loads a checkpoint (``ugarl-checkpoint/2``: networks, normalisers, replay buffer), draws
``--batches`` replay batches as an update burst does, and for each computes the critic's and
the actor's loss gradients twice, with ``learner_precision`` float32 and bfloat16, from the
same parameters. Prints, per network, the median cosine similarity of the two gradients and
the median relative norm of their difference, next to the same figures for two float32
gradients on independent batches (how much one batch's gradient varies anyway), and the TD
targets' and Q predictions' error in bfloat16. No parameter is stepped.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import load, machine
from worker.contract.config import TrainConfig
from worker.core.checkpoint import load_checkpoint
from worker.core.collector import task_dims
from worker.core.ddpg import DDPG
from worker.core.envs import make_task
from worker.core.precision import learner_autocast
from worker.core.replay import HERBuffer
from worker.core.train import _horizon_reward_max


def flat_grad(module: torch.nn.Module) -> torch.Tensor:
    return torch.cat([p.grad.reshape(-1) for p in module.parameters() if p.grad is not None])


def gradients(agent: DDPG, batch, precision: str) -> tuple[torch.Tensor, torch.Tensor, dict]:
    """Critic and actor loss gradients of one update (as DDPG.update computes them)."""
    agent.precision = precision
    for net in (agent.critic, agent.actor):
        net.zero_grad(set_to_none=True)
    with learner_autocast(precision):
        pred, _ = agent.critic_prediction(torch.cat([batch.x, batch.u], -1))
    ((pred - batch.y).pow(2).mean(-1)).sum().backward()
    g_critic = flat_grad(agent.critic)
    x = batch.x[0]
    agent.critic.requires_grad_(False)
    with learner_autocast(precision):
        a = agent.actor(x)
        q = agent.actor_q(torch.cat([x, a], -1))
    (-q.mean() + agent.cfg.action_l2 * a.pow(2).mean()).backward()
    agent.critic.requires_grad_(True)
    return g_critic, flat_grad(agent.actor), {"q": pred.detach().float()}


def cosine(a: torch.Tensor, b: torch.Tensor) -> float:
    return float(torch.nn.functional.cosine_similarity(a, b, dim=0))


def rel(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).norm() / b.norm())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("checkpoint", type=Path)
    ap.add_argument("--batches", type=int, default=40)
    args = ap.parse_args()

    state = load_checkpoint(args.checkpoint)
    cfg = TrainConfig.model_validate(state["config"])
    task = make_task(cfg)
    dims = task_dims(task)
    agent = DDPG(cfg, dims, _horizon_reward_max(cfg), seed=cfg.seed)
    agent.load_state_dict(state["agent"])
    buffer = HERBuffer(
        cfg.buffer_size, task.max_steps, dims.obs, dims.goal, dims.act, cfg.her_k, task.reward
    )
    buffer.load_state_dict(state["buffer"])
    task.close()
    torch.set_num_threads(1)

    # The same replay rows with TD targets in each precision, and independent float32 rows.
    def burst(precision: str, seed: int) -> list:
        agent.precision, agent.rng = precision, np.random.default_rng(seed)
        return list(agent.batches(buffer, args.batches))

    b32, b16, other = burst("float32", 123), burst("bfloat16", 123), burst("float32", 7)
    y_err = torch.cat([(a.y - b.y).abs().reshape(-1) for a, b in zip(b32, b16, strict=True)])
    y_abs = torch.cat([a.y.abs().reshape(-1) for a in b32])

    rows: dict[str, list[float]] = {k: [] for k in ("cc", "cr", "ac", "ar", "nc", "na", "q")}
    for i, batch in enumerate(b32):
        c32, a32, o32 = gradients(agent, batch, "float32")
        c16, a16, o16 = gradients(agent, batch, "bfloat16")
        c_other, a_other, _ = gradients(agent, other[i], "float32")
        rows["cc"].append(cosine(c16, c32))
        rows["cr"].append(rel(c16, c32))
        rows["ac"].append(cosine(a16, a32))
        rows["ar"].append(rel(a16, a32))
        rows["nc"].append(cosine(c_other, c32))
        rows["na"].append(cosine(a_other, a32))
        rows["q"].append(float((o16["q"] - o32["q"]).abs().mean()))

    med = {k: float(np.median(v)) for k, v in rows.items()}
    print(f"machine: {machine()}; load {load()}")
    print(
        f"checkpoint: {args.checkpoint.name} ({cfg.task}/{cfg.critic}, "
        f"{state['env_steps']:,} steps); {args.batches} batches of {cfg.batch_size}"
    )
    print("| | critic gradient | actor gradient |")
    print("| --- | ---: | ---: |")
    print(f"| cosine(bfloat16, float32), same batch | {med['cc']:.4f} | {med['ac']:.4f} |")
    print(f"| relative norm of the difference | {med['cr']:.4f} | {med['ar']:.4f} |")
    print(f"| cosine(float32, float32), another batch | {med['nc']:.4f} | {med['na']:.4f} |")
    print(
        f"TD targets: mean |y| {float(y_abs.mean()):.3f}, mean |y_bf16 - y_f32| "
        f"{float(y_err.mean()):.4f} (max {float(y_err.max()):.3f}); "
        f"Q prediction: mean |dQ| {med['q']:.4f}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
