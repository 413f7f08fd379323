"""A study's stored runs, read once: by config and seed, with cached evaluations and grids, and
the statistic of a claim's measure on one run (:class:`StudyRuns`); a line's legend
(:func:`label`). Read by the per-figure results (:mod:`worker.study.results`) and the claims
(:mod:`worker.study.claims`) alike.
"""

from __future__ import annotations

import copy
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from worker.study import stats
from worker.study.model import GRID_STATISTICS, Claim, Figure, Filter, Measure, Study
from worker.study.select import StoredRuns, figure_config_seeds, group_runs, study_tag
from worker.study.source import Record, Source

_NAMES = {"nn": "NN", "mc_dropout": "MC Dropout", "ensemble": "Deep Ensemble"}


def label(flt: Filter) -> str:
    """A line's legend: 'MC Dropout p=0.2 ρ=1', 'argmax', 'NN' ..."""
    parts: list[str] = []
    for k, v in flt.items():
        if k == "task":
            continue
        if k == "critic":
            parts.append(_NAMES.get(v, str(v)))
        elif k == "dropout":
            parts.append(f"p={v:g}")
        elif k == "ucb_rho":
            parts.append(f"ρ={v:g}")
        elif k == "goal_selection":
            parts.append(str(v))
        elif k == "alpha2":
            parts.append(f"α2={v:g}")
        elif k == "mc_samples":
            parts.append(f"N={v}")
        elif k == "input_dropout":
            parts.append("input dropout" if v else "no input dropout")
        elif k == "learner_masks":
            parts.append("row masks" if v == "row" else "network masks")
        else:
            parts.append(f"{k}={v}")
    return " ".join(parts) or str(flt.get("task", "all"))


def _footprint(run: Mapping[str, Any]) -> list[float]:
    """The obstacle's footprint (x0, x1, y0, y1) from the run's config (centre +- half size)."""
    (px, py, _), (sx, sy, _) = run["config"]["obstacle_pos"], run["config"]["obstacle_size"]
    return [px - sx, px + sx, py - sy, py + sy]


class StudyRuns:
    """Stored runs plus cached per-run reads and statistics."""

    def __init__(self, study: Study, source: Source, seeds: list[int]) -> None:
        self.study, self.source, self.seeds = study, source, seeds
        records = source.runs(study_tag(study))
        self.stored: StoredRuns = group_runs(study, records)
        #: Every stored run by id: a continued run's lineage (``continued_from``).
        self.by_id: dict[int, Mapping[str, Any]] = {r["id"]: r for r in records}
        self._evals: dict[int, list[Record]] = {}
        self._grids: dict[tuple[int, int], Record | None] = {}
        self._grid_eps: dict[int, list[int]] = {}
        #: The registering commit (``worker.study.registration``), set by :func:`compute`.
        self.registration: Any = None

    def with_seeds(self, seeds: list[int]) -> StudyRuns:
        """The same stored runs and cached reads, over ``seeds``."""
        view = copy.copy(self)
        view.seeds = seeds
        return view

    def confirmatory(self, run: Mapping[str, Any]) -> bool:
        """Whether ``run`` started after the registering commit (a study that registers
        nothing counts every run: there is no rule commit to be after)."""
        if self.study.registration is None:
            return True
        return self.after_registration(run)

    def after_registration(self, run: Mapping[str, Any]) -> bool:
        """Whether ``run`` and every run it continues (``continued_from``: it starts from their
        checkpoint and rows) started after the registering commit; False where a run of the
        lineage is not stored, since it may have trained before."""
        if self.registration is None:
            return False
        seen: set[int] = set()
        current: Mapping[str, Any] | None = run
        while current is not None:
            if not self.registration.is_after(current):
                return False
            parent = current.get("continued_from")
            if parent is None:
                return True
            if parent in seen:
                return False
            seen.add(parent)
            current = self.by_id.get(parent)
        return False

    def of(
        self, cfg: Mapping[str, Any], seeds: Iterable[int] | None = None
    ) -> dict[int, dict[str, Any]]:
        """The stored run per seed of ``cfg`` (of ``seeds``, default every seed read)."""
        return self.stored.runs(cfg, self.seeds if seeds is None else seeds)

    def figure_seeds(self, fig: Figure) -> dict[str, list[int]]:
        """Config key -> the seeds the figure wants of it, within the seeds read."""
        return figure_config_seeds(fig, self.study.seeds, self.seeds)

    def evaluations(self, run: Mapping[str, Any]) -> list[Record]:
        rid = run["id"]
        if rid not in self._evals:
            self._evals[rid] = self.source.evaluations(rid)
        return self._evals[rid]

    def grid(self, run: Mapping[str, Any], episode: int) -> Record | None:
        """The grid at ``episode``; negative counts from the run's last grid."""
        rid = run["id"]
        if episode < 0:
            if rid not in self._grid_eps:
                self._grid_eps[rid] = self.source.grid_episodes(rid)
            eps = self._grid_eps[rid]
            if len(eps) < -episode:
                return None
            episode = eps[episode]
        if (rid, episode) not in self._grids:
            self._grids[(rid, episode)] = self.source.grid(rid, episode)
        return self._grids[(rid, episode)]

    def statistic(
        self, run: Mapping[str, Any], claim: Claim, measure: Measure, metric: str | None
    ) -> float | None:
        """A measure of ``claim`` on one run; None unless the run finished (succeeded)."""
        if run["status"] != "succeeded":
            return None
        name = measure.statistic
        if name == "wall_time":
            return self.source.wall_time(run["id"])
        if name in GRID_STATISTICS:
            vals = []
            for ep in claim.episodes:
                g = self.grid(run, ep)
                if g is None:
                    continue
                if name == "chosen_goal_percentile":
                    v = stats.chosen_goal_percentile(g)
                elif name == "obstacle_footprint_sigma_ratio":
                    # A task without the box: the same footprint, where the box would be.
                    box = g if g.get("obstacle") else {**g, "obstacle": _footprint(run)}
                    v = stats.obstacle_sigma_ratio(box, claim.radius)
                else:
                    v = stats.obstacle_sigma_ratio(g)
                if v is not None:
                    vals.append(v)
            return float(np.mean(vals)) if vals else None
        x, y = stats.curve(self.evaluations(run), metric or "test_success")
        budget = float(run["config"]["steps"])
        if not len(x):
            return None
        if name == "auc":
            return stats.auc(x, y)
        if name == "auc_first_quarter":
            # At least the first evaluation, for budgets whose quarter ends before it.
            return stats.auc(x, y, max(budget / 4, x[0]))
        if name == "steps_to_threshold":
            return stats.steps_to_threshold(x, y, measure.threshold, budget, measure.window)
        if name == "final":
            return stats.final(x, y, budget)
        raise ValueError(f"unknown statistic {name}")
