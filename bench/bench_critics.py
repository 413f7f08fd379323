"""Per-call cost of every critic, in the form of the paper's Table I.

Run: ``.venv/bin/python bench/bench_critics.py`` (options: ``--threads 1 2``, ``--reps``,
``--out``). Writes a Markdown table to ``docs/benchmarks_critics.md`` and its data to
``docs/benchmarks_critics.json`` (what the study report's Table I reads).

What is timed, per critic (3 x 256 ReLU layers, input 10 + 3 + 4 = 17 as for ``reach``):

* **training**: one critic update at batch 256: forward, MSE loss (+ Concrete Dropout's
  regulariser), backward, ``torch.optim.Adam`` step (default implementation, as
  ``worker/core/ddpg.py`` uses it; a second row uses ``fused=True``, ratios to NN's fused step).
  ``mc_dropout`` / ``concrete_dropout`` use one stochastic pass (the dropout training
  objective; docs/architecture.md), the ensemble trains its M members on M different
  batches ``[M, 256, 17]`` with the sum of the members' losses; ``svi`` one sampled network
  plus the ELBO's KL / N (its ``regularisation``). An extra row gives the
  dropout update with N = 10 passes, which the UCB term of eq. 11 needs.
* **training, bfloat16**: the fused step with its forward under
  ``learner_precision=bfloat16`` (hidden-layer GEMMs in bfloat16; ``worker/core/precision.py``).
* **whole DDPG update**: ``DDPG.update`` as the trainer's burst calls it (its share of the
  burst's HER sampling and batched TD-target passes, ``DDPG.batches``, then the critic step
  and the actor step through the critic), in float32 and in bfloat16, inside
  ``flush_denormals`` like the trainer's burst.
* the bfloat16 update again with ``learner_masks='row'`` (dropout critics: a mask per row in
  the target's and the actor's pass instead of one sampled network shared by the batch).
* **inference**: predictive mean and variance (eqs. 5/6, 8/9) at batch 256 under
  ``torch.inference_mode``: N = ``mc_samples`` = 10 passes (svi: sampled networks), M = 5
  members, one pass for nn.
* **scoring**: the same at batch 1000 (``n_candidates``, paper IV-A's candidate goals).
* the same two with ``shared_masks=True`` (dropout critics: masks per pass, shared by the
  rows, i.e. N sampled networks; see ``MCDropoutCritic.forward``).

Variants are interleaved (every repetition times each variant once, in a shuffled order) so
that drifting machine load hits all of them alike; the table shows medians.
"""

from __future__ import annotations

import argparse
import json
import random
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from common import load, machine  # noqa: E402  (bench/common.py)

from worker.contract.config import LearnerMasks, TrainConfig  # noqa: E402
from worker.core.critics import Critic, make_critic, predictive  # noqa: E402
from worker.core.ddpg import DDPG, Dims  # noqa: E402
from worker.core.precision import Precision, flush_denormals, learner_autocast  # noqa: E402
from worker.core.replay import synthetic_buffer  # noqa: E402
from worker.study.tables import critics_table  # noqa: E402

IN_DIM = 10 + 3 + 4  # reach: observation, goal, action
BATCH = 256
CANDIDATES = 1000
CRITICS = ("mc_dropout", "concrete_dropout", "ensemble", "svi", "nn")  # Table I's order
LABELS = {
    "mc_dropout": "MC Dropout",
    "concrete_dropout": "Concrete Dropout",
    "ensemble": "Deep Ensemble",
    "svi": "SVI",
    "nn": "NN",
}


def train_step(critic: Critic, samples: int, batch: int, fused: bool = False) -> Callable[[], None]:
    """A closure doing one critic update (forward, loss, backward, Adam step)."""
    opt = torch.optim.Adam(critic.parameters(), lr=1e-3, fused=fused or None)
    if critic.n_samples > 1 and not critic.stochastic:  # ensemble: one batch per member
        x = torch.randn(critic.n_samples, batch, IN_DIM)
        y = torch.randn(critic.n_samples, batch)
    else:
        x = torch.randn(batch, IN_DIM)
        y = torch.randn(batch)

    def step() -> None:
        q = critic(x, samples)
        if samples > 1 and critic.stochastic:
            q = predictive(q)[0]  # eq. 11 uses E[Q] (+ rho sigma) of N passes
            loss = (q - y).square().mean()
        else:
            loss = (q - y).square().mean(dim=-1).sum()  # ensemble: sum of member losses
        loss = loss + critic.regularisation()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    return step


def train_step_bf16(critic: Critic, batch: int) -> Callable[[], None]:
    """The fused training step with the forward under ``learner_precision=bfloat16``."""
    step = train_step(critic, 1, batch, fused=True)

    def call() -> None:
        with learner_autocast("bfloat16"):
            step()

    return call


def ddpg_update(
    critic: str, precision: Precision, masks: LearnerMasks = "network"
) -> Callable[[], None]:
    """One whole update as the trainer's burst runs it: its share of the burst's batch sampling
    and TD-target passes (``DDPG.batches``), then ``DDPG.update``'s critic and actor steps."""
    dims = Dims(obs=10, goal=3, act=4)
    cfg = TrainConfig(critic=critic, learner_precision=precision, learner_masks=masks)
    agent = DDPG(cfg, dims, reward_max=1.0, seed=0)
    buf = synthetic_buffer(100, 50, dims.obs, dims.goal, dims.act)

    batches = agent.batches(buf, 1 << 62)  # an endless burst: sampling and targets by group

    def call() -> None:
        with flush_denormals():  # as the trainer runs its bursts
            agent.update(next(batches))

    return call


def infer(critic: Critic, batch: int, shared_masks: bool = False) -> Callable[[], None]:
    x = torch.randn(batch, IN_DIM)

    def call() -> None:
        critic.mean_var(x, shared_masks=shared_masks)

    return call


def measure(
    cases: dict[str, Callable[[], None]], reps: int, warmup: int
) -> tuple[dict[str, float], dict[str, float]]:
    """Median wall-clock and median CPU seconds (of this thread) per call of each case.

    Interleaved and shuffled per repetition. The CPU time of the calling thread excludes
    the time this process waits while other processes hold the cores, so with one torch
    thread it is the robust number on a shared machine; with more threads only wall-clock
    time means anything (the worker threads' CPU time is not counted).
    """
    wall: dict[str, list[float]] = {k: [] for k in cases}
    cpu: dict[str, list[float]] = {k: [] for k in cases}
    order = list(cases)
    for r in range(warmup + reps):
        random.shuffle(order)
        for k in order:
            c0, t0 = time.thread_time(), time.perf_counter()
            cases[k]()
            t1, c1 = time.perf_counter(), time.thread_time()
            if r >= warmup:
                wall[k].append(t1 - t0)
                cpu[k].append(c1 - c0)
    med = statistics.median
    return {k: med(v) for k, v in wall.items()}, {k: med(v) for k, v in cpu.items()}


def run(
    threads: int, reps: int, warmup: int, seed: int
) -> tuple[dict[str, dict[str, float]], dict[str, dict[str, float]]]:
    """Wall-clock and thread-CPU medians, ``{row: {critic: seconds}}``."""
    torch.set_num_threads(threads)
    torch.manual_seed(seed)
    random.seed(seed)
    cfg = {c: TrainConfig(critic=c) for c in CRITICS}
    critics = {c: make_critic(cfg[c], IN_DIM) for c in CRITICS}
    # Separate instances for training so that inference always sees the same weights.
    trainees = {c: make_critic(cfg[c], IN_DIM) for c in CRITICS}
    cases: dict[str, Callable[[], None]] = {}
    for c in CRITICS:
        cases[f"train/{c}"] = train_step(trainees[c], 1, BATCH)
        cases[f"train_fused/{c}"] = train_step(make_critic(cfg[c], IN_DIM), 1, BATCH, fused=True)
        cases[f"infer/{c}"] = infer(critics[c], BATCH)
        cases[f"score/{c}"] = infer(critics[c], CANDIDATES)
        cases[f"train_bf16/{c}"] = train_step_bf16(make_critic(cfg[c], IN_DIM), BATCH)
        cases[f"update/{c}"] = ddpg_update(c, "float32")
        cases[f"update_bf16/{c}"] = ddpg_update(c, "bfloat16")
    for c in ("mc_dropout", "concrete_dropout"):
        cases[f"infer_shared/{c}"] = infer(critics[c], BATCH, shared_masks=True)
        cases[f"score_shared/{c}"] = infer(critics[c], CANDIDATES, shared_masks=True)
        cases[f"train_ucb/{c}"] = train_step(make_critic(cfg[c], IN_DIM), cfg[c].mc_samples, BATCH)
        cases[f"update_row_bf16/{c}"] = ddpg_update(c, "bfloat16", "row")
    results = []
    for med in measure(cases, reps, warmup):
        out: dict[str, dict[str, float]] = {}
        for key, t in med.items():
            row, c = key.split("/")
            out.setdefault(row, {})[c] = t
        results.append(out)
    return results[0], results[1]


ROWS = {
    "train": "Training step, B=256 (1 pass; M batches)",
    "train_fused": "Training step, B=256, `Adam(fused=True)`",
    "train_bf16": "Training step, B=256, fused, `learner_precision=bfloat16`",
    "train_ucb": "Training step, B=256, N=10 passes (eq. 11)",
    "update": "Whole DDPG update (target, critic + actor steps), B=256, float32",
    "update_bf16": "Whole DDPG update, B=256, `learner_precision=bfloat16`",
    "update_row_bf16": "Whole DDPG update, B=256, bfloat16, `learner_masks='row'`",
    "infer": "Inference: mean+var, B=256 (N=10 / M=5)",
    "score": "Candidate scoring: mean+var, B=1000",
    "infer_shared": "Inference, B=256, `shared_masks=True`",
    "score_shared": "Candidate scoring, B=1000, `shared_masks=True`",
}
#: The NN cell each row's ratios refer to.
BASE = {
    "train_ucb": "train",
    "infer_shared": "infer",
    "score_shared": "score",
    "update_row_bf16": "update_bf16",
}


def milliseconds(res: dict[str, dict[str, float]]) -> dict[str, dict[str, float]]:
    return {row: {c: t * 1e3 for c, t in cells.items()} for row, cells in res.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--reps", type=int, default=200, help="timed repetitions per variant")
    ap.add_argument("--warmup", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "benchmarks_critics.md")
    args = ap.parse_args()

    cmd = "bench/bench_critics.py " + " ".join(sys.argv[1:])
    parts = [
        "# Critic benchmarks (cf. the paper's Table I)",
        "",
        f"Command: `.venv/bin/python {cmd.strip()}`  ",
        f"Machine: {machine()}.  ",
        f"Medians of {args.reps} interleaved repetitions (after {args.warmup} warm-up), "
        "milliseconds per call and ratio to NN in the same row (rows without an NN cell "
        "are relative to NN's cell in the row of the same operation). Network 3 x 256 "
        "ReLU, input 17 (reach), float32 unless the row says bfloat16, CPU.",
        "",
        "Reading the numbers: N = 10 passes are 10x the multiply-adds of one pass and M = 5 "
        "members 5x; batching only wins back what a larger GEMM gains in efficiency over "
        "NN's one small pass (why the ensemble lands below 5x), and the dropout critics add "
        "the masks' random draws on top (`shared_masks=True` removes most of them). On a "
        "shared machine the thread-CPU "
        "table (1 thread) is the robust one: wall-clock medians include time spent waiting "
        "for cores held by other processes, and with 2 threads a busy machine stalls "
        "torch's worker threads (compare the load averages).",
        "",
    ]
    # The data the study report reads (Table I), beside the Markdown; the tables are rendered
    # from it with the report's own function.
    data: dict[str, Any] = {
        "command": f".venv/bin/python {cmd.strip()}",
        "machine": machine(),
        "reps": args.reps,
        "warmup": args.warmup,
        "critics": list(CRITICS),
        "labels": LABELS,
        "rows": ROWS,
        "base": BASE,
        "threads": {},
    }
    for threads in args.threads:
        before = load()
        wall, cpu = run(threads, args.reps, args.warmup, args.seed)
        after = load()
        loads = f"Load averages (1, 5, 15 min) {before} before, {after} after."
        measured: dict[str, Any] = {
            "wall_ms": milliseconds(wall),
            "load_before": before,
            "load_after": after,
        }
        if threads == 1:
            measured["cpu_ms"] = milliseconds(cpu)
        data["threads"][str(threads)] = measured
        sections = [(f"## torch.set_num_threads({threads}): wall-clock", measured["wall_ms"])]
        if threads == 1:
            sections.append(
                ("## torch.set_num_threads(1): CPU time of the thread", measured["cpu_ms"])
            )
        for title, cells in sections:
            text = critics_table(cells, data)
            print(f"\n{title}\n\n{text}\n\n{loads}\n", flush=True)
            parts += [title, "", text, "", loads, ""]
        # Written after every thread count, so a long run keeps what it measured.
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text("\n".join(parts))
        args.out.with_suffix(".json").write_text(json.dumps(data, indent=1) + "\n")
    print(f"wrote {args.out} and {args.out.with_suffix('.json')}")


if __name__ == "__main__":
    main()
