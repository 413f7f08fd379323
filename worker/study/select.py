"""Which configs a study wants, which stored runs belong to which figure line, what is missing.

Runs are identified by the study's tag (``study:<name>``) and config equality: a stored run's
config and a wanted config are both normalised through ``TrainConfig`` (defaults filled in,
fields this version does not know dropped, the seed set aside), so a run queued by any client
with the same config and seed counts as present and is never submitted twice.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from pydantic import ValidationError

from worker.contract.config import TrainConfig
from worker.contract.fields import NAME_MAX
from worker.contract.naming import run_name
from worker.contract.ranges import RangeError, parse_values
from worker.study.model import Figure, Filter, Study, StudyError

#: Preference when several stored runs share a config and seed (a retry, a duplicate).
_STATUS_RANK = {"succeeded": 0, "running": 1, "queued": 2, "failed": 3, "cancelled": 4}


def study_tag(study: Study) -> str:
    return f"study:{study.name}"


def normalize(raw: Mapping[str, Any]) -> dict[str, Any] | None:
    """The full config without its seed, or None when this version cannot read it."""
    known = {k: v for k, v in raw.items() if k in TrainConfig.model_fields}
    try:
        cfg = TrainConfig.model_validate(known).model_dump(mode="json")
    except ValidationError:
        return None
    cfg.pop("seed")
    return cfg


def config_key(cfg: Mapping[str, Any]) -> str:
    return json.dumps(cfg, sort_keys=True)


def matches(cfg: Mapping[str, Any], flt: Filter) -> bool:
    return all(_same(cfg.get(k), v) for k, v in flt.items())


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, list | tuple) and isinstance(b, list | tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return a == b


def figure_configs(fig: Figure) -> list[dict[str, Any]]:
    """The figure's distinct normalised configs, in sweep order."""
    return [cfg for cfg, _ in _figure_sweep_configs(fig)]


def _figure_sweep_configs(fig: Figure, every: bool = False) -> list[tuple[dict[str, Any], Any]]:
    """(config, its sweep) in sweep order; the first sweep per config unless ``every``."""
    out: dict[str, dict[str, Any]] = {}
    pairs: list[tuple[dict[str, Any], Any]] = []
    for i, sweep in enumerate(fig.sweeps):
        for raw in sweep.configs():
            try:
                known = TrainConfig.model_validate(raw).model_dump(mode="json")
            except ValidationError as exc:
                err = exc.errors(include_url=False)[0]
                loc = ".".join(str(p) for p in err["loc"])
                raise StudyError(
                    f"figure {fig.id}: sweeps[{i}] makes an invalid config {raw}: "
                    f"{loc}: {err['msg']}"
                ) from None
            known.pop("seed")
            key = config_key(known)
            if every or key not in out:
                pairs.append((out.setdefault(key, known), sweep))
    return pairs


def resolve(fig: Figure, flt: Filter, task: str | None = None) -> dict[str, Any]:
    """The one config of ``fig`` (on ``task``, when given) that ``flt`` selects."""
    found = [
        c for c in figure_configs(fig) if (task is None or c["task"] == task) and matches(c, flt)
    ]
    where = f"figure {fig.id}" + (f" ({task})" if task else "")
    if not found:
        raise StudyError(f"{where}: {flt} selects none of the figure's configs")
    if len(found) > 1:
        differ = sorted(k for k in found[0] if any(c[k] != found[0][k] for c in found))
        raise StudyError(
            f"{where}: {flt} selects {len(found)} configs (they differ in {', '.join(differ)})"
        )
    return found[0]


def claim_task(fig: Figure) -> str | None:
    """The task a claim's filter is read on when it does not name one (single-task figures)."""
    return fig.task if fig.kind in ("curves", "heatmaps") else None


def check_selections(study: Study) -> None:
    """Every budget, line, row and claim of the study resolves to exactly one config."""
    for fig in study.figures:
        budgets = {task: steps for task, steps, _ in fig.budgets()}
        for cfg in figure_configs(fig):
            if cfg["task"] not in budgets:
                raise StudyError(f"figure {fig.id}: a sweep makes a {cfg['task']} run; no panel")
            if cfg["steps"] != budgets[cfg["task"]]:
                raise StudyError(
                    f"figure {fig.id}: a {cfg['task']} sweep runs {cfg['steps']} steps, "
                    f"the figure's budget is {budgets[cfg['task']]}"
                )
        for task, _, _ in fig.budgets():
            for flt in fig.rows or fig.lines:
                resolve(fig, flt, task)
        for claim in fig.claims:
            for flt in [*claim.select, *claim.baseline]:
                resolve(fig, flt, claim_task(fig))


@dataclass
class Wanted:
    """A config the study wants, the figures using it and the seeds it wants it with."""

    config: dict[str, Any]
    figures: list[str]
    seeds: list[int]


def wanted(
    study: Study,
    only: Iterable[str] | None = None,
    seeds: Iterable[int] | None = None,
    where: Filter | None = None,
) -> dict[str, Wanted]:
    """Distinct configs of the (selected) figures, each with every figure that draws it.

    ``where`` keeps the configs whose fields equal its values (``--where task=push``).
    Seeds: a sweep's own ``seeds`` (narrowed to ``seeds`` when given), else ``seeds`` or the
    study's; a config drawn by several sweeps wants the union.
    """
    chosen = set(only) if only else None
    if chosen:
        unknown = chosen - {f.id for f in study.figures}
        if unknown:
            raise StudyError(f"--only: no figure {', '.join(sorted(unknown))} in {study.name}")
    given = None if seeds is None else list(seeds)
    out: dict[str, Wanted] = {}
    for fig in study.figures:
        if chosen is not None and fig.id not in chosen:
            continue
        per_config = figure_config_seeds(fig, study.seeds, given)
        for cfg in figure_configs(fig):
            key = config_key(cfg)
            if not where or matches(cfg, where):
                w = out.setdefault(key, Wanted(cfg, [], []))
                w.seeds = sorted(set(w.seeds) | set(per_config[key]))
    if where and not out:
        shown = ",".join(f"{k}={v}" for k, v in where.items())
        raise StudyError(f"--where {shown}: selects none of the chosen figures' configs")
    for fig in study.figures:  # tag a config with every figure that draws it
        for cfg in figure_configs(fig):
            found = out.get(config_key(cfg))
            if found is not None and fig.id not in found.figures:
                found.figures.append(fig.id)
    return out


def figure_config_seeds(
    fig: Figure, default: Iterable[int], given: Iterable[int] | None = None
) -> dict[str, list[int]]:
    """Config key -> the seeds the figure's sweeps want of it (union over its sweeps; a sweep
    without ``seeds`` wants ``default``), narrowed to (or, for a sweep without seeds,
    replaced by) the ``given`` ones."""
    default, given = list(default), None if given is None else list(given)
    out: dict[str, set[int]] = {}
    for cfg, sweep in _figure_sweep_configs(fig, every=True):
        if sweep.seeds is None:
            seeds = set(default if given is None else given)
        else:
            seeds = set(sweep.seeds) if given is None else set(sweep.seeds) & set(given)
        out.setdefault(config_key(cfg), set()).update(seeds)
    return {k: sorted(v) for k, v in out.items()}


def budget_key(cfg: Mapping[str, Any]) -> str:
    """The config key without the budget: runs that differ only in ``steps``."""
    return config_key({k: v for k, v in cfg.items() if k != "steps"})


@dataclass
class StoredRuns:
    """The study's stored runs, by config key and seed (the preferred run per seed), and the
    succeeded runs with a checkpoint by config-without-steps and seed (what can be continued)."""

    by_config: dict[str, dict[int, dict[str, Any]]] = field(default_factory=dict)
    continuable: dict[str, dict[int, list[dict[str, Any]]]] = field(default_factory=dict)
    #: Succeeded runs not used because a later succeeded run has their config and seed (the
    #: report lists them: which of two finished runs counts is not chosen by its result).
    superseded: list[int] = field(default_factory=list)

    def runs(self, cfg: Mapping[str, Any], seeds: Iterable[int]) -> dict[int, dict[str, Any]]:
        got = self.by_config.get(config_key(cfg), {})
        return {s: got[s] for s in seeds if s in got}

    def shorter(self, cfg: Mapping[str, Any], seed: int) -> dict[str, Any] | None:
        """The longest succeeded run of ``cfg`` and ``seed`` at a smaller budget, if any."""
        found = [
            r
            for r in self.continuable.get(budget_key(cfg), {}).get(seed, [])
            if r["config"]["steps"] < cfg["steps"]
        ]
        return max(found, key=lambda r: (r["config"]["steps"], r["id"]), default=None)


def group_runs(study: Study, runs: Iterable[Mapping[str, Any]]) -> StoredRuns:
    """Group run records (``GET /api/runs`` items) of the study by normalised config and seed."""
    tag = study_tag(study)
    out = StoredRuns()
    for run in runs:
        if tag not in (run.get("tags") or []):
            continue
        cfg = normalize(run["config"])
        if cfg is None:
            continue
        seed = int(run["config"].get("seed", 0))
        slot = out.by_config.setdefault(config_key(cfg), {})
        old = slot.get(seed)
        if old is None or _better(run, old):
            slot[seed] = dict(run)
        if old is not None and old["status"] == run["status"] == "succeeded":
            out.superseded.append(min(old["id"], run["id"]))
        if run["status"] == "succeeded" and run.get("checkpoint_episode") is not None:
            base = out.continuable.setdefault(budget_key(cfg), {})
            base.setdefault(seed, []).append({**run, "config": {**cfg, "seed": seed}})
    return out


def _better(a: Mapping[str, Any], b: Mapping[str, Any]) -> bool:
    ra, rb = _STATUS_RANK.get(a["status"], 9), _STATUS_RANK.get(b["status"], 9)
    return ra < rb or (ra == rb and a["id"] > b["id"])


@dataclass
class Submission:
    """What a config lacks: the seeds to queue (one ``POST /api/runs`` body) and, per seed,
    the shorter run to continue to the config's budget instead (``POST /api/runs/{id}/continue``).
    """

    config: dict[str, Any]
    seeds: list[int]
    tags: list[str]
    continues: dict[int, int] = field(default_factory=dict)
    point: dict[str, Any] = field(default_factory=dict)  # what its runs' names show

    def body(self) -> dict[str, Any]:
        return {"config": self.config, "seeds": self.seeds, "tags": self.tags}

    def continue_body(self) -> dict[str, Any]:
        return {"steps": self.config["steps"], "tags": self.tags}


def plan(
    study: Study,
    stored: StoredRuns,
    only: Iterable[str] | None = None,
    seeds: Iterable[int] | None = None,
    where: Filter | None = None,
    fresh: bool = False,
) -> list[Submission]:
    """What to submit so that every wanted config has a run for every wanted seed.

    A seed whose config has a succeeded run at a smaller budget (the study's budget was
    raised) continues that run rather than starting over: the continued run equals a run
    trained to the new budget from the start. ``fresh``: start over anyway.
    """
    out = []
    every = [w.config for w in wanted(study).values()]
    for w in wanted(study, only, seeds, where).values():
        have = stored.runs(w.config, w.seeds)
        missing = [s for s in w.seeds if s not in have]
        if not missing:
            continue
        tags = [study_tag(study), *(f"figure:{f}" for f in w.figures)]
        sub = Submission(w.config, [], tags, point=distinguishing(w.config, every))
        for seed in missing:
            shorter = None if fresh else stored.shorter(w.config, seed)
            if shorter is None:
                sub.seeds.append(seed)
            else:
                sub.continues[seed] = int(shorter["id"])
        out.append(sub)
    return out


@dataclass(frozen=True)
class QueuedRun:
    """One run of a submission: ``seed`` of ``sub.config``, new or continuing run ``continues``."""

    sub: Submission
    seed: int
    continues: int | None = None

    @property
    def name(self) -> str:
        """The run's name: task, critic, what sets its config apart from the study's other
        configs of that task and critic (``push/mc_dropout/dropout=0.2/learner_masks=row/s5``),
        the seed; so the dashboard tells a study's lines apart. A name past the API's limit
        falls back to ``task/critic/s<seed>``."""
        cfg = {**self.sub.config, "seed": self.seed}
        name = run_name(cfg, self.sub.point)
        return name if len(name) <= NAME_MAX else run_name(cfg)

    def body(self) -> dict[str, Any]:
        """``POST /api/runs`` for this seed alone."""
        return {**self.sub.body(), "seeds": [self.seed], "name": self.name}


def distinguishing(cfg: Mapping[str, Any], configs: Iterable[Mapping[str, Any]]) -> dict[str, Any]:
    """The fields where ``configs`` of ``cfg``'s task and critic differ and ``cfg`` leaves the
    defaults (its seed and budget aside), in the config's field order."""
    siblings = [c for c in configs if (c["task"], c["critic"]) == (cfg["task"], cfg["critic"])]
    default = TrainConfig(task=cfg["task"], critic=cfg["critic"]).model_dump(mode="json")
    return {
        k: v
        for k, v in cfg.items()
        if k not in ("task", "critic", "seed", "steps")
        and v != default.get(k)
        and any(c.get(k) != v for c in siblings)
    }


def queue_order(subs: Iterable[Submission]) -> list[QueuedRun]:
    """The runs of ``subs`` in the order to queue them (workers take the oldest first).

    Runs of one budget (task and steps) stay together, budgets in the order the study names
    them; within a budget, seed by seed: every config's run of a seed before any run of the
    next. Claims pair configs by seed, so a study stopped halfway has whole pairs rather than
    some lines finished and the lines they are compared with not started.
    """
    groups: dict[tuple[str, int], list[QueuedRun]] = {}
    for sub in subs:
        runs = [QueuedRun(sub, seed) for seed in sub.seeds]
        runs += [QueuedRun(sub, seed, run_id) for seed, run_id in sub.continues.items()]
        groups.setdefault((sub.config["task"], int(sub.config["steps"])), []).extend(runs)
    out: list[QueuedRun] = []
    for runs in groups.values():
        out += sorted(runs, key=lambda r: r.seed)  # stable: configs of a seed in study order
    return out


def parse_seeds(text: str) -> list[int]:
    """``0:5`` (stop excluded), ``0:10:2`` or ``0,1,4``: the contract's range syntax."""
    try:
        seeds = parse_values("seed", text)
    except RangeError as exc:
        raise StudyError(f"seeds: {exc.message}") from None
    if len(set(seeds)) != len(seeds):
        raise StudyError(f"seeds: {text!r} repeats a seed")
    return seeds


def parse_where(text: str) -> Filter:
    """``task=push,critic=mc_dropout,dropout=0.2``: config fields and the values to keep."""
    out: Filter = {}
    for item in (part.strip() for part in text.split(",")):
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise StudyError(f"where: {item!r} is not key=value")
        if key not in TrainConfig.model_fields or key == "seed":
            raise StudyError(f"where: {key!r} is not a config field (seeds: use --seeds)")
        try:
            value = json.loads(raw)
        except ValueError:
            value = raw.strip()
        out[key] = value
    return out
