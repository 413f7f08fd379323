"""The typed model of a study file (``studies/<name>.toml``).

A study lists figures (and tables); each figure names the sweeps that produce it (base
config + grid, as ``POST /api/sweeps`` takes them), the budget they run with, the metric it
draws, what it draws (lines, panels, heatmap rows) and the claims it tests. A claim names a
statistic over seeds, which runs it compares, and its decision rule, written before any
number is in. Reading a study file (and checking that every line, row and claim picks exactly one
config of its figure) is :mod:`worker.study.load`'s.
"""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from worker.contract.config import TASKS, TrainConfig

#: The study files' folder: the default of ``ugarl study`` and of the server's ``studies_dir``
#: setting (``UGARL_STUDIES_DIR``), which reads it from here.
STUDIES_DIR = Path(__file__).resolve().parents[2] / "studies"

#: A selection of runs by config values, e.g. ``{critic = "mc_dropout", dropout = 0.2}``.
Filter = dict[str, Any]

Statistic = Literal[
    "auc",
    "auc_first_quarter",
    "steps_to_threshold",
    "final",
    "chosen_goal_percentile",
    "obstacle_sigma_ratio",
    "obstacle_footprint_sigma_ratio",
    "wall_time",
]
#: Statistics read from a run's uncertainty grids rather than its evaluation curve.
GRID_STATISTICS = frozenset(
    {"chosen_goal_percentile", "obstacle_sigma_ratio", "obstacle_footprint_sigma_ratio"}
)
#: Statistics where a smaller value is better (a claim "select is faster" compares
#: baseline - select, so that "above 0" always means "select is better").
LOWER_IS_BETTER = frozenset({"steps_to_threshold"})
#: Statistics bounded above by 1 (success fractions): their headroom is 1 - the baseline's mean.
SUCCESS_STATISTICS = frozenset({"auc", "auc_first_quarter", "final"})
CurveMetric = Literal["test_success", "safe_success"]


class StudyError(ValueError):
    """A study file that does not describe a runnable study; the message names the place."""


def _check_fields(keys: Any, where: str) -> None:
    for key in keys:
        if key == "seed":
            raise ValueError(f"{where}: 'seed' comes from the study's seeds, not from a config")
        if key not in TrainConfig.model_fields:
            raise ValueError(f"{where}: '{key}' is not a TrainConfig field")


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Sweep(_Strict):
    """A base config times a grid over config fields (the body of ``POST /api/sweeps``).

    ``seeds``: the seeds this sweep wants (default: the study's); ``[]`` draws its configs
    as figure lines without running them (a setting not registered to run)."""

    base: dict[str, Any] = Field(default_factory=dict)
    grid: dict[str, list[Any]] = Field(default_factory=dict)
    seeds: list[int] | None = None

    @model_validator(mode="after")
    def _fields(self) -> Sweep:
        _check_fields(self.base, "base")
        _check_fields(self.grid, "grid")
        for key, values in self.grid.items():
            if not values:
                raise ValueError(f"grid.{key}: empty list")
        return self

    def configs(self) -> list[dict[str, Any]]:
        """Every combination as a raw config (base updated with one grid point)."""
        keys = list(self.grid)
        return [
            {**self.base, **dict(zip(keys, combo, strict=True))}
            for combo in itertools.product(*(self.grid[k] for k in keys))
        ]


class Panel(_Strict):
    """One panel of a multi-task figure: its task, budget and (optional) smoothing."""

    task: str
    steps: int = Field(gt=0)
    smooth: int | None = Field(None, ge=0, description="Episodes of the moving average.")

    @field_validator("task")
    @classmethod
    def _task(cls, v: str) -> str:
        if v not in TASKS:
            raise ValueError(f"unknown task '{v}'; one of {', '.join(TASKS)}")
        return v


class Measure(_Strict):
    """One statistic a claim is tested on (a claim may name several: "learns faster" is
    steps to 0.5, steps to 0.9 and the first-quarter AUC)."""

    statistic: Statistic
    threshold: float = Field(0.9, gt=0, le=1, description="Success of steps_to_threshold.")
    window: int = Field(
        1, ge=1, le=20, description="steps_to_threshold: evaluations in the trailing mean."
    )

    @property
    def name(self) -> str:
        if self.statistic == "steps_to_threshold":
            return f"steps_to_{self.threshold:g}"
        return self.statistic


class Claim(_Strict):
    """A sentence of the paper, the statistic that tests it, and the rule that decides it.

    Registered analysis (``Study.registration``): per measure and pair, the per-seed values of
    ``select`` and its baseline are paired by seed where both have the seed (the same seed
    gives both configs the same initial weights and evaluation goals), and the primary
    numbers are a paired t-interval and an exact sign-flip permutation test of the mean
    difference (``worker.study.stats``); the bootstrap interval is kept as a secondary
    column. A claim's one-sided p-value is the largest over its measures and pairs (it holds
    only if every one does: an intersection-union test), and the claims of ``family =
    "paper"`` are Holm-adjusted together; ``family = "check"`` (deviation checks, controls)
    are reported unadjusted and two-sided and decide nothing about the paper.

    With ``baseline``: per seed, the statistic of ``select`` minus (``ratio``: the log of
    divided by) that of each baseline; without: ``select``'s statistic against ``against``.
    ``expect = "above"``: the claim is that the difference lies above the reference
    (``against``, 0 or a ratio of 1), and it is contradicted below ``contradict_below``
    (default: the reference). ``expect = "not_above"``: an advantage larger than the margin
    (``margin``, or ``margin_of_headroom`` of the baseline's headroom) is excluded, and it is
    contradicted above the reference. ``expect = "differ"`` (checks, exploratory): two-sided.
    How the tests decide is ``worker.study.claims``.
    """

    id: str = Field(pattern=r"^[a-z0-9][a-z0-9_.-]*$")
    text: str
    statistic: Statistic | None = None
    measures: list[Measure] = Field(
        default_factory=list, description="Several statistics (instead of 'statistic')."
    )
    select: list[Filter] = Field(min_length=1)
    baseline: list[Filter] = Field(default_factory=list)
    metric: CurveMetric | None = None
    against: float | None = None
    contradict_below: float | None = None
    ratio: bool = False
    expect: Literal["above", "not_above", "differ"] = "above"
    margin: float = Field(0.0, ge=0)
    margin_of_headroom: float | None = Field(
        None,
        gt=0,
        lt=1,
        description="not_above: the margin as this fraction of the baseline's headroom "
        "(1 - its mean for a success statistic; its mean steps for steps_to_threshold).",
    )
    threshold: float = Field(0.9, gt=0, le=1, description="Success of steps_to_threshold.")
    window: int = Field(1, ge=1, le=20, description="steps_to_threshold's trailing mean.")
    radius: float = Field(
        0.1, ge=0, le=1, description="Obstacle statistics: metres around the obstacle."
    )
    episodes: list[int] = Field(default_factory=list)
    family: Literal["paper", "check", "exploratory"] = Field(
        "paper",
        description="paper: Holm-adjusted with the paper's claims; check: a registered "
        "deviation check, unadjusted; exploratory: found in the data, unadjusted, reported "
        "apart from the registered verdicts.",
    )
    seeds: list[int] | None = Field(
        None, description="Confirmatory seeds (default: the registration's)."
    )
    bench: str | None = Field(
        None,
        description="wall_time from a benchmark CSV (repo-relative; rows rep, critic, "
        "seconds) instead of the study's runs: interleaved reps on a quiet machine.",
    )
    rule: str = Field(min_length=10)
    by_construction: str | None = Field(
        None,
        description="Why the claim holds by construction (the report counts it apart).",
    )

    @field_validator("baseline", mode="before")
    @classmethod
    def _one_or_many(cls, v: Any) -> Any:
        return [v] if isinstance(v, dict) else v

    @model_validator(mode="after")
    def _consistent(self) -> Claim:
        for f in [*self.select, *self.baseline]:
            _check_fields(f, f"claim {self.id}")
        if (self.statistic is None) == (not self.measures):
            raise ValueError(f"claim {self.id}: give 'statistic' or 'measures' (one of them)")
        for m in self.measure_list():
            if m.statistic in GRID_STATISTICS and not self.episodes:
                raise ValueError(f"claim {self.id}: {m.statistic} needs 'episodes'")
        if self.bench is not None and (self.statistic != "wall_time" or not self.baseline):
            raise ValueError(f"claim {self.id}: 'bench' reads wall_time against a baseline")
        if self.expect == "differ" and self.family == "paper":
            raise ValueError(f"claim {self.id}: 'differ' is for family 'check' or 'exploratory'")
        if not self.baseline and self.against is None:
            raise ValueError(f"claim {self.id}: give a baseline or a value 'against'")
        if len(self.select) > 1 and self.baseline:
            raise ValueError(f"claim {self.id}: one 'select' when comparing with a baseline")
        if self.expect == "not_above" and not self.baseline:
            raise ValueError(f"claim {self.id}: 'not_above' compares with a baseline")
        if self.seeds is not None and len(set(self.seeds)) != len(self.seeds):
            raise ValueError(f"claim {self.id}: seeds repeat")
        return self

    def measure_list(self) -> list[Measure]:
        """The claim's measures: ``measures``, or the one of ``statistic``."""
        if self.measures:
            return list(self.measures)
        assert self.statistic is not None
        return [Measure(statistic=self.statistic, threshold=self.threshold, window=self.window)]

    @property
    def reference(self) -> float:
        """The value the interval is compared with (0 for a difference, 1 for a ratio)."""
        if self.against is not None:
            return self.against
        return 1.0 if self.ratio else 0.0

    @property
    def lower_reference(self) -> float:
        return self.reference if self.contradict_below is None else self.contradict_below


FigureKind = Literal["heatmaps", "curves", "panels", "table"]


class Figure(_Strict):
    """A figure or table of the paper (or a control beyond it)."""

    id: str = Field(pattern=r"^[a-z0-9][a-z0-9_.-]*$")
    title: str
    kind: FigureKind
    task: str | None = None
    steps: int | None = Field(None, gt=0)
    metric: Literal["test_success", "safe_success", "sigma"] | None = None
    smooth: int = Field(0, ge=0, description="Episodes of the trailing moving average.")
    episodes: list[int] = Field(default_factory=list)
    rows: list[Filter] = Field(default_factory=list)
    lines: list[Filter] = Field(default_factory=list)
    panels: list[Panel] = Field(default_factory=list)
    sweeps: list[Sweep] = Field(default_factory=list)
    claims: list[Claim] = Field(default_factory=list)
    source: Literal["bench"] | None = None
    paper: dict[str, float] = Field(
        default_factory=dict, description="The paper's numbers for a table (critic -> value)."
    )
    paper_note: str | None = None
    note: str | None = Field(None, description="What the report says about this figure's runs.")

    @model_validator(mode="after")
    def _kind(self) -> Figure:
        need: dict[str, tuple[str, ...]] = {
            "heatmaps": ("task", "steps", "episodes", "rows", "sweeps"),
            "curves": ("task", "steps", "metric", "lines", "sweeps"),
            "panels": ("metric", "lines", "panels", "sweeps"),
            "table": ("source",),
        }
        for name in need[self.kind]:
            if getattr(self, name) in (None, []):
                raise ValueError(f"figure {self.id}: a '{self.kind}' figure needs '{name}'")
        if self.task is not None and self.task not in TASKS:
            raise ValueError(f"figure {self.id}: unknown task '{self.task}'")
        for f in [*self.rows, *self.lines]:
            _check_fields(f, f"figure {self.id}")
        return self

    def budgets(self) -> list[tuple[str, int, int]]:
        """(task, steps, smoothing) of each panel; one entry for single-task figures."""
        if self.kind == "panels":
            return [
                (p.task, p.steps, self.smooth if p.smooth is None else p.smooth)
                for p in self.panels
            ]
        if self.task is None or self.steps is None:
            return []
        return [(self.task, self.steps, self.smooth)]


class Cost(_Strict):
    """A measured run that prices runs which have not finished yet (CPU-hours of the rest)."""

    task: str
    critic: str
    steps: int = Field(gt=0)
    seconds: float = Field(gt=0, description="Wall time of that run.")
    cores: int = Field(ge=1, description="Cores the run kept busy.")
    critic_factor: dict[str, float] = Field(
        default_factory=dict, description="Wall time of a critic relative to ``critic``."
    )

    def seconds_of(self, cfg: dict[str, Any]) -> float:
        """Wall seconds of one run of ``cfg``, by steps and critic (1x for unknown critics)."""
        factor = self.critic_factor.get(cfg["critic"], 1.0) / self.critic_factor.get(
            self.critic, 1.0
        )
        return self.seconds * cfg["steps"] / self.steps * factor

    def cpu_hours(self, wall_seconds: float) -> float:
        """CPU-hours of ``wall_seconds`` spent keeping ``cores`` cores busy."""
        return wall_seconds * self.cores / 3600


class Registration(_Strict):
    """The analysis rules, fixed in a dated commit before the runs that decide the claims.

    ``id`` is a marker that first appears in the study file in that commit: the report finds
    the commit by it (``worker.study.registration``), prints its hash and time, and counts a
    run as confirmatory only if it started after that time; earlier runs are post hoc.
    """

    id: str = Field(pattern=r"^[a-z0-9][a-z0-9_.-]*$")
    date: str = Field(pattern=r"^\d{4}-\d{2}-\d{2}")
    seeds: list[int] = Field(min_length=1, description="Fresh seeds of the confirmatory runs.")
    alpha: float = Field(0.05, gt=0, lt=0.5, description="Family-wise error rate (Holm).")
    rules: str = Field(min_length=10, description="The rules in words, as the report prints.")


class Deviation(_Strict):
    """Where the reproduction departs from the paper, why, and the check (a claim of family
    "check") that shows whether it matters, if one was run."""

    id: str = Field(pattern=r"^[a-z0-9][a-z0-9_.-]*$")
    paper: str = Field(min_length=3, description="What the paper says or does.")
    ours: str = Field(min_length=3, description="What this reproduction does.")
    why: str = Field(min_length=3)
    check: str | None = Field(None, description="The claim id that measures whether it matters.")


class Study(_Strict):
    name: str = Field(pattern=r"^[a-z0-9][a-z0-9_-]*$")
    title: str
    seeds: list[int] = Field(min_length=1)
    cost: Cost | None = None
    registration: Registration | None = None
    figures: list[Figure] = Field(min_length=1)
    deviations: list[Deviation] = Field(default_factory=list)

    @model_validator(mode="after")
    def _unique(self) -> Study:
        for what, ids in (
            ("figure", [f.id for f in self.figures]),
            ("claim", [c.id for f in self.figures for c in f.claims]),
        ):
            dup = {i for i in ids if ids.count(i) > 1}
            if dup:
                raise ValueError(f"duplicate {what} id(s): {', '.join(sorted(dup))}")
        if len(set(self.seeds)) != len(self.seeds) or min(self.seeds) < 0:
            raise ValueError("seeds: distinct non-negative integers")
        claim_ids = {c.id for f in self.figures for c in f.claims}
        for d in self.deviations:
            if d.check is not None and d.check not in claim_ids:
                raise ValueError(f"deviation {d.id}: check '{d.check}' is no claim of the study")
        return self

    def figure(self, figure_id: str) -> Figure:
        for f in self.figures:
            if f.id == figure_id:
                return f
        raise StudyError(f"study {self.name} has no figure '{figure_id}'")

    def claims(self) -> list[tuple[Figure, Claim]]:
        return [(f, c) for f in self.figures for c in f.claims]

    def all_seeds(self) -> list[int]:
        """Every seed the study names: its own, the registration's, the sweeps' and claims'."""
        seeds = set(self.seeds)
        if self.registration is not None:
            seeds.update(self.registration.seeds)
        for fig in self.figures:
            for sweep in fig.sweeps:
                seeds.update(sweep.seeds or [])
            for claim in fig.claims:
                seeds.update(claim.seeds or [])
        return sorted(seeds)

    def claim_seeds(self, claim: Claim) -> list[int]:
        """The seeds that decide ``claim``: its own, the registration's, or the study's."""
        if claim.seeds is not None:
            return list(claim.seeds)
        if self.registration is not None:
            return list(self.registration.seeds)
        return list(self.seeds)
