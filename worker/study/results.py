"""A study's results from its stored runs: progress, figure series, heatmaps, claims, Table I.

:func:`compute` returns one JSON-able dict; the report (``worker.study.report``) writes it as
Markdown, PNGs and CSVs, and ``GET /api/studies/{name}`` returns it to the Studies page, so
both show the same numbers. Statistics use finished (succeeded) runs only; the curves also
draw runs still training, point by point over the seeds that have reached that point.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Callable, Iterable, Mapping
from typing import Any

import numpy as np

from worker.study import stats
from worker.study.claims import claim_results
from worker.study.model import Figure, Filter, Study
from worker.study.runs import StudyRuns, label
from worker.study.select import config_key, figure_configs, resolve, wanted
from worker.study.source import Source


def _config_label(cfg: Mapping[str, Any]) -> str:
    """The label of a config by the fields a study varies (critic, rate, rho, goal rule, and
    the deviation checks' input dropout, N, learner masks and alpha2 where they differ from the
    default)."""
    flt: dict[str, Any] = {"critic": cfg["critic"]}
    if cfg["critic"] in ("mc_dropout", "concrete_dropout"):
        flt["dropout"] = cfg["dropout"]
        if cfg.get("ucb_rho"):
            flt["ucb_rho"] = cfg["ucb_rho"]
        if cfg.get("goal_selection") != "argmax":
            flt["goal_selection"] = cfg["goal_selection"]
        if cfg.get("input_dropout"):
            flt["input_dropout"] = True
        if cfg.get("mc_samples", 10) != 10:
            flt["mc_samples"] = cfg["mc_samples"]
        if cfg.get("learner_masks", "network") != "network":
            flt["learner_masks"] = cfg["learner_masks"]
    if cfg.get("alpha2", 1.0) != 1.0:
        flt["alpha2"] = cfg["alpha2"]
    return label(flt)


# --------------------------------------------------------------------------- progress


#: Finished runs per (task, critic) whose training time prices the runs still to train.
ETA_SAMPLE = 3


def _eta(
    remaining: list[dict[str, Any]],
    finished: list[dict[str, Any]],
    running: int,
    trained: Callable[[Mapping[str, Any]], float | None],
) -> float | None:
    """Seconds until the submitted runs are done: the median training seconds per step of the
    newest :data:`ETA_SAMPLE` finished runs of each (task, critic) still to train (their last
    episode's ``wall_time``; start to finish counts the hours a run waited, requeued, or the
    machine was off), divided among the runs training side by side."""
    if not remaining:
        return 0.0
    done = sorted(
        (r for r in finished if r["status"] == "succeeded"), key=lambda r: r["id"], reverse=True
    )

    def rates(runs: Iterable[Mapping[str, Any]]) -> list[float]:
        out = []
        for run in runs:
            sec = trained(run)
            steps = run.get("env_steps") or run["config"]["steps"]
            if sec is not None and steps:
                out.append(sec / steps)
            if len(out) == ETA_SAMPLE:
                break
        return out

    per_step: dict[tuple[str, str], list[float]] = {}
    for task, critic in {(r["config"]["task"], r["config"]["critic"]) for r in remaining}:
        per_step[(task, critic)] = rates(
            r for r in done if (r["config"]["task"], r["config"]["critic"]) == (task, critic)
        )
    everything = [x for v in per_step.values() for x in v] or rates(done)
    if not everything:
        return None
    total = 0.0
    for run in remaining:
        cfg = run["config"]
        rate = per_step.get((cfg["task"], cfg["critic"])) or everything
        left = max(0, cfg["steps"] - (run.get("env_steps") or 0))
        total += statistics.median(rate) * left
    return total / max(1, running)


def progress(study: Study, runs: StudyRuns, only: Iterable[str] | None = None) -> dict[str, Any]:
    """Runs done / total per figure and overall, what is missing, and an ETA."""
    wants = wanted(study, only, runs.seeds)
    counts = {"succeeded": 0, "running": 0, "queued": 0, "failed": 0, "cancelled": 0}
    missing: list[dict[str, Any]] = []
    submitted: list[dict[str, Any]] = []
    finished: list[dict[str, Any]] = []
    unfinished: dict[tuple[str, str, str], list[int]] = {}
    left_steps: dict[tuple[str, str, str], int] = {}  # steps still to train, per line and status
    left_seconds: dict[tuple[str, str, str], float] = {}
    cost = study.cost
    versions: dict[str, int] = {}  # code version -> finished runs it trained
    for w in wants.values():
        have = runs.of(w.config)
        for seed in w.seeds:
            run = have.get(seed)
            if run is None:
                missing.append({**w.config, "seed": seed})
                continue
            counts[run["status"]] = counts.get(run["status"], 0) + 1
            (submitted if run["status"] in ("queued", "running") else finished).append(run)
            if run["status"] != "succeeded":
                key = (w.config["task"], _config_label(w.config), run["status"])
                unfinished.setdefault(key, []).append(seed)
                left = max(0, int(w.config["steps"]) - int(run.get("env_steps") or 0))
                left_steps[key] = left_steps.get(key, 0) + left
                if cost is not None:
                    rest = cost.seconds_of({**w.config, "steps": left})
                    left_seconds[key] = left_seconds.get(key, 0.0) + rest
            else:
                version = run.get("code_version") or "unknown"
                versions[version] = versions.get(version, 0) + 1
    total = sum(len(w.seeds) for w in wants.values())
    figures = {}
    for fig in study.figures:
        if only and fig.id not in only:
            continue
        per = runs.figure_seeds(fig)
        done = sum(
            1
            for c in figure_configs(fig)
            for r in runs.of(c, per[config_key(c)]).values()
            if r["status"] == "succeeded"
        )
        figures[fig.id] = {"done": done, "total": sum(len(v) for v in per.values())}
    missing_seconds = sum(cost.seconds_of(c) for c in missing) if cost else None
    by_task: dict[str, dict[str, Any]] = {}
    for c in missing:
        t = by_task.setdefault(
            c["task"],
            {"runs": 0, "steps": c["steps"], "wall_hours": 0.0, "cpu_hours": 0.0, "critics": {}},
        )
        t["runs"] += 1
        t["critics"][c["critic"]] = t["critics"].get(c["critic"], 0) + 1
        if cost is not None:
            sec = cost.seconds_of(c)
            t["wall_hours"] += sec / 3600
            t["cpu_hours"] += cost.cpu_hours(sec)
    return {
        "total": total,
        "done": counts["succeeded"],
        "counts": counts,
        "missing": len(missing),
        # Of them, those of the registration's seeds (the others could only be post hoc).
        "missing_registered": sum(
            1
            for c in missing
            if study.registration is None or c["seed"] in study.registration.seeds
        ),
        "missing_cpu_hours": None
        if cost is None or missing_seconds is None
        else cost.cpu_hours(missing_seconds),
        "missing_wall_hours": None if missing_seconds is None else missing_seconds / 3600,
        "missing_by_task": by_task,
        "unfinished": [
            {
                "task": t,
                "line": line,
                "status": st,
                "seeds": seeds,
                "steps_left": left_steps[(t, line, st)],
                "cpu_hours_left": None
                if cost is None
                else cost.cpu_hours(left_seconds[(t, line, st)]),
            }
            for (t, line, st), seeds in sorted(unfinished.items())
        ],
        "unfinished_cpu_hours": None
        if cost is None
        else cost.cpu_hours(sum(left_seconds.values())),
        "missing_lines": _missing_lines(missing),
        "eta_seconds": _eta(
            submitted, finished, counts["running"], lambda r: runs.source.wall_time(r["id"])
        ),
        "code_versions": dict(sorted(versions.items(), key=lambda kv: -kv[1])),
        "figures": figures,
    }


def _missing_lines(missing: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The registered runs not submitted yet, by task and line (config label), with seeds."""
    out: dict[tuple[str, str, int], list[int]] = {}
    for c in missing:
        key = (c["task"], _config_label(c), c["steps"])
        out.setdefault(key, []).append(int(c["seed"]))
    return [
        {"task": t, "line": line, "steps": steps, "seeds": sorted(seeds)}
        for (t, line, steps), seeds in sorted(out.items())
    ]


# --------------------------------------------------------------------------- figures


def _window(smooth: int, cfg: Mapping[str, Any]) -> int:
    """A moving average over ``smooth`` training episodes, in evaluation epochs."""
    return max(1, round(smooth / cfg["eval_every"])) if smooth else 1


def _drawn(run: Mapping[str, Any]) -> bool:
    return run["status"] in ("succeeded", "running")


def _panel_phase(runs: StudyRuns, fig: Figure, task: str) -> str:
    """What a panel draws: the confirmatory runs once any of its lines has one, else the
    runs from before the registration (post hoc), so a curve never mixes the two."""
    for flt in fig.lines:
        for run in runs.of(resolve(fig, flt, task)).values():
            if _drawn(run) and runs.confirmatory(run):
                return "confirmatory"
    return "post_hoc"


def _line(
    runs: StudyRuns, fig: Figure, flt: Filter, task: str, smooth: int, phase: str = "post_hoc"
) -> dict[str, Any]:
    cfg = resolve(fig, flt, task)
    metric = fig.metric or "test_success"
    have = runs.of(cfg)
    by_x: dict[float, list[float]] = {}
    seeds_used = []
    per_run = []
    for seed, run in sorted(have.items()):
        if not _drawn(run) or runs.confirmatory(run) != (phase == "confirmatory"):
            continue
        x, y = stats.curve(runs.evaluations(run), metric)
        if not len(x):
            continue
        seeds_used.append(seed)
        drawn = stats.moving_average(y, _window(smooth, cfg))
        for xi, yi in zip(x, drawn, strict=True):
            by_x.setdefault(float(xi), []).append(float(yi))
        per_run.append({"line": label(flt), **_run_row(run, seed, x, y, drawn, cfg["steps"])})
    xs = sorted(by_x)
    bands = stats.mean_t_bands([by_x[x] for x in xs])
    out = {
        "label": label(flt),
        "filter": flt,
        "config_key": config_key(cfg),
        "seeds": seeds_used,
        "finished": sum(1 for r in have.values() if r["status"] == "succeeded"),
        "submitted": len(have),
        "wanted": runs.figure_seeds(fig)[config_key(cfg)],
        "runs": per_run,
        "x": xs,
        "mean": [b.estimate for b in bands],
        "low": [b.low for b in bands],
        "high": [b.high for b in bands],
        "n": [b.n[0] for b in bands],
    }
    out["legend"] = legend_name(out)
    return out


#: Panels at this budget or more list each run (one run there is hours of training).
LONG_BUDGET = 100_000
#: The levels a run's row reports the first step at (on its curve as drawn), and its reading:
#: learns from the first, at the ceiling from the second.
RUN_LEVELS = (0.5, 0.9)


def reading(last_tenth: float | None) -> str:
    """A long run in words: where its last tenth of the budget lies (None: still training)."""
    if last_tenth is None:
        return "training"
    learns, ceiling = RUN_LEVELS
    if stats.reaches(last_tenth, ceiling):
        return "at the ceiling"
    return "learns" if stats.reaches(last_tenth, learns) else "not learnt"


def _run_row(
    run: Mapping[str, Any],
    seed: int,
    x: np.ndarray,
    y: np.ndarray,
    drawn: np.ndarray,
    budget: float,
) -> dict[str, Any]:
    """One run of a line: where its drawn curve first reaches each of :data:`RUN_LEVELS` (None:
    not reached, which ``unreached`` words for the run: "never" once finished, else "not yet"),
    and, once finished, its mean over the last tenth of the budget."""
    reached = {}
    for level in RUN_LEVELS:
        hit = np.nonzero(stats.reaches(drawn, level))[0]
        reached[str(level)] = float(x[hit[0]]) if len(hit) else None
    finished = run["status"] == "succeeded"
    last = stats.final(x, y, budget) if finished else None
    return {
        "seed": seed,
        "run_id": run["id"],
        "status": run["status"],
        "steps": float(x[-1]),
        "reached": reached,
        "unreached": "never" if finished else "not yet",
        "last_tenth": last,
        "reading": reading(last),
    }


def full_points(line: Mapping[str, Any]) -> list[tuple[float, float | None]]:
    """``(x, mean)`` at the points where every seed of the line is present (not a point that a
    run still training has not reached)."""
    seeds = len(line["seeds"])
    ns = line.get("n") or [seeds] * len(line["x"])
    return [(x, m) for x, m, n in zip(line["x"], line["mean"], ns, strict=True) if n == seeds]


def legend_name(line: Mapping[str, Any]) -> str:
    """The legend entry: the line's label and n, with where n falls when a seed's run stops
    short of the others (a run still training)."""
    seeds = len(line["seeds"])
    ns = line.get("n") or []
    if not ns or min(ns) == seeds:
        return f"{line['label']} (n={seeds})"
    full = [x for x, _ in full_points(line)]
    if not full:
        return f"{line['label']} (n={min(ns)}-{max(ns)})"
    if full[-1] == line["x"][-1]:  # every seed at the end: some lack a point in between
        short = sum(n < seeds for n in ns)
        return f"{line['label']} (n={seeds}; {min(ns)} at {short} of {len(ns)} points)"
    return f"{line['label']} (n={seeds} to {int(full[-1]):,} steps, then {min(ns)})"


def _heatmap_row(runs: StudyRuns, fig: Figure, flt: Filter) -> dict[str, Any]:
    cfg = resolve(fig, flt, fig.task)
    have = runs.of(cfg)
    # The paper shows one seed: the lowest finished one, confirmatory first (else the lowest
    # that trains).
    order = sorted(
        have.items(),
        key=lambda kv: (kv[1]["status"] != "succeeded", not runs.confirmatory(kv[1]), kv[0]),
    )
    row: dict[str, Any] = {"label": label(flt), "filter": flt, "seed": None, "run_id": None}
    cells: list[dict[str, Any]] = []
    for seed, run in order:
        if run["status"] not in ("succeeded", "running"):
            continue
        row["seed"], row["run_id"] = seed, run["id"]
        row["phase"] = "confirmatory" if runs.confirmatory(run) else "post_hoc"
        for ep in fig.episodes:
            g = runs.grid(run, ep)
            if g is None:
                cells.append({"episode": ep, "grid": None})
                continue
            values = np.asarray(g["values"], dtype=np.float64)
            cells.append(
                {
                    "episode": ep,
                    "grid_episode": g["episode"],
                    "shape": list(values.shape),
                    "extent": g["extent"],
                    "values": [[_round(v) for v in r] for r in values.tolist()],
                    "goal": g.get("goal"),
                    "initial_pos": g.get("initial_pos"),
                    "obstacle": g.get("obstacle"),
                    "goal_percentile": stats.chosen_goal_percentile(g),
                }
            )
        break
    row["cells"] = cells
    return row


def _round(v: float) -> float | None:
    return None if not math.isfinite(v) else float(f"{v:.5g}")


def _table(runs: StudyRuns, fig: Figure) -> dict[str, Any]:
    """Table I: median training time per critic over the finished seeds, ratio to the first."""
    rows = []
    base = None
    for flt in fig.lines:
        cfg = resolve(fig, flt, fig.task)
        times = [
            runs.source.wall_time(r["id"])
            for r in runs.of(cfg).values()
            if r["status"] == "succeeded"
        ]
        secs = [s for s in times if s is not None]
        med = statistics.median(secs) if secs else None
        if base is None:
            base = med
        paper = fig.paper.get(cfg["critic"])
        paper_base = fig.paper.get(fig.lines[0].get("critic", ""))
        rows.append(
            {
                "label": label(flt),
                "critic": cfg["critic"],
                "seconds": secs,
                "median_seconds": med,
                "ratio": None if med is None or not base else med / base,
                "paper_minutes": paper,
                "paper_ratio": None if paper is None or not paper_base else paper / paper_base,
            }
        )
    return {"rows": rows, "paper_note": fig.paper_note}


def figure_result(runs: StudyRuns, fig: Figure) -> dict[str, Any]:
    out: dict[str, Any] = {
        "id": fig.id,
        "title": fig.title,
        "kind": fig.kind,
        "metric": fig.metric,
        "budgets": [{"task": t, "steps": s} for t, s, _ in fig.budgets()],
        "note": fig.note,
    }
    cfgs = figure_configs(fig)
    per = runs.figure_seeds(fig)
    used = [
        r
        for c in cfgs
        for r in runs.of(c, per[config_key(c)]).values()
        if r["status"] == "succeeded"
    ]
    out["runs_finished"] = len(used)
    out["runs_total"] = sum(len(v) for v in per.values())
    out["seeds_finished"] = sorted({int(r["config"]["seed"]) for r in used})
    if fig.kind in ("curves", "panels"):
        out["panels"] = []
        for task, steps, smooth in fig.budgets():
            phase = _panel_phase(runs, fig, task)
            lines = [_line(runs, fig, flt, task, smooth, phase) for flt in fig.lines]
            per_run = [r for ln in lines for r in ln.pop("runs")]
            out["panels"].append(
                {
                    "task": task,
                    "steps": steps,
                    "smooth": smooth,
                    "phase": phase,
                    "lines": lines,
                    # One row per run where a run is hours of training (the report's table).
                    "runs": per_run if steps >= LONG_BUDGET else [],
                }
            )
    elif fig.kind == "heatmaps":
        out["episodes"] = fig.episodes
        out["rows"] = [_heatmap_row(runs, fig, flt) for flt in fig.rows]
    elif fig.kind == "table":
        out["table"] = _table(runs, fig)
    out["claims"] = [c.id for c in fig.claims]
    return out


def compute(
    study: Study,
    source: Source,
    seeds: Iterable[int] | None = None,
    only: Iterable[str] | None = None,
    study_file: Any = None,
    registration: Any = None,
) -> dict[str, Any]:
    """Everything the report and the Studies page show, from the runs ``source`` holds.

    ``registration``: the registering commit (default: found by git for ``study_file``)."""
    from worker.study.registration import find_registration

    only_set = set(only) if only else None
    runs = StudyRuns(study, source, list(study.all_seeds() if seeds is None else seeds))
    reg = registration if registration is not None else find_registration(study, study_file)
    runs.registration = reg
    figs = [f for f in study.figures if only_set is None or f.id in only_set]
    return {
        "name": study.name,
        "title": study.title,
        "seeds": runs.seeds,
        "registration": None
        if study.registration is None
        else {
            **study.registration.model_dump(),
            **(reg.as_dict() if reg else {}),
            "runs": registration_runs(runs),
        },
        "progress": progress(study, runs, only_set),
        "figures": [figure_result(runs, f) for f in figs],
        # A verdict is decided on the seeds its rule names, whichever seeds the view reads.
        "claims": claim_results(runs.with_seeds(study.all_seeds()), figs),
    }


def registration_runs(runs: StudyRuns) -> dict[str, Any]:
    """The study's finished runs (of the configs and seeds it wants) that started after the
    registering commit, and before it."""
    after, before = 0, 0
    first_after = None
    versions: dict[str, int] = {}  # code version -> runs after the registration
    for w in wanted(runs.study, seeds=runs.seeds).values():
        for run in runs.of(w.config, w.seeds).values():
            if run["status"] != "succeeded":
                continue
            if runs.after_registration(run):
                after += 1
                first_after = min(first_after or run["started_at"], run["started_at"])
                v = run.get("code_version") or "unknown"
                versions[v] = versions.get(v, 0) + 1
            else:
                before += 1
    return {
        "after": after,
        "before": before,
        "first_after": first_after,
        "versions": versions,
        "superseded": sorted(runs.stored.superseded),
    }
