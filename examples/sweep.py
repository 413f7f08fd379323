"""Submit a sweep over seeds x dropout rates, wait for it, print the comparison.

Plain HTTP with httpx only (no ugarl imports), so it runs anywhere the API is
reachable:

    python examples/sweep.py --api http://127.0.0.1:8000 [--token T] [--steps 3000] [--seeds 3]

Runs are trained by whatever workers serve the API (``ugarl serve`` starts
some; ``ugarl worker --api URL`` adds more on other machines).
"""

from __future__ import annotations

import argparse
import time

import httpx

# A small planar reach problem that trains in a minute or two per run on a laptop.
BASE = {"task": "reach_2d", "critic": "mc_dropout", "eval_every": 4}
DROPOUTS = [0.1, 0.3]
FINISHED = {"succeeded", "failed", "cancelled"}  # worker.contract.statuses.FINISHED_STATUSES


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--api", default="http://127.0.0.1:8000")
    ap.add_argument("--token", default=None)
    ap.add_argument("--steps", type=int, default=3000, help="env steps per run")
    ap.add_argument("--seeds", type=int, default=3, help="seeds per dropout rate")
    args = ap.parse_args()
    base = {**BASE, "steps": args.steps}
    grid = {"seed": list(range(args.seeds)), "dropout": DROPOUTS}
    headers = {"Authorization": f"Bearer {args.token}"} if args.token else {}
    api = httpx.Client(base_url=args.api.rstrip("/") + "/api", headers=headers, timeout=30)

    # 1. Submit: the API validates every combination and answers 422 naming the field.
    resp = api.post(
        "/sweeps", json={"base": base, "grid": grid, "name": "example: seeds x dropout"}
    )
    if resp.status_code == 422:
        raise SystemExit(f"rejected: {resp.json()['detail']}")
    resp.raise_for_status()
    sweep = resp.json()["sweep"]
    run_ids = [r["id"] for r in resp.json()["runs"]]
    print(f"sweep {sweep['id']}: runs {run_ids}")

    # 2. Poll until every run is finished.
    while True:
        runs = api.get(f"/sweeps/{sweep['id']}").json()["runs"]
        done = [r for r in runs if r["status"] in FINISHED]
        steps = sum(r["env_steps"] for r in runs)
        total = sum(r["total_steps"] for r in runs)
        print(f"  {len(done)}/{len(runs)} runs finished, {steps}/{total} env steps", flush=True)
        if len(done) == len(runs):
            break
        time.sleep(5)
    for r in runs:
        print(
            f"  run {r['id']} {r['name']}: {r['status']}, test success {r['latest_test_success']}"
        )

    # 3. Compare: test success aggregated over seeds, one group per dropout rate.
    cmp = api.get(
        "/compare",
        params={
            "runs": ",".join(map(str, run_ids)),
            "metric": "test_success",
            "group_by": "dropout",
        },
    ).json()
    print(
        f"\n{cmp['metric']} by {', '.join(cmp['group_by'])} (final point, mean over seeds, 95% CI):"
    )
    for g in cmp["groups"]:
        if not g["mean"]:
            print(f"  {g['label']}: no evaluations")
            continue
        print(
            f"  {g['label']:<16} n={g['n'][-1]}  mean={g['mean'][-1]:.3f}  "
            f"CI=[{g['ci_low'][-1]:.3f}, {g['ci_high'][-1]:.3f}]  at {g['env_steps'][-1]} steps"
        )


if __name__ == "__main__":
    main()
