"""The study's progress names every submitted run that has not finished, by line and status."""

from __future__ import annotations

import statistics
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import pytest

from worker.study.load import load_study
from worker.study.registration import RegistrationCommit
from worker.study.report import markdown
from worker.study.results import StudyRuns, compute, progress
from worker.study.select import resolve, wanted
from worker.study.source import CsvSource, RecordingSource


class Stored:
    """A Source of stored run records only (no run has results yet)."""

    def __init__(self, runs: list[dict[str, Any]]) -> None:
        self._runs = runs

    def runs(self, tag: str) -> list[dict[str, Any]]:
        return [r for r in self._runs if tag in r["tags"]]

    def evaluations(self, run_id: int) -> list[dict[str, Any]]:
        return []

    def wall_time(self, run_id: int) -> float | None:
        return None

    def last_episode(self, run_id: int) -> None:
        return None

    def grid_episodes(self, run_id: int) -> list[int]:
        return []

    def grid(self, run_id: int, episode: int) -> None:
        return None


@pytest.mark.slow
def test_unfinished_runs_are_listed_by_line_status_and_seeds() -> None:
    study = load_study("paper")
    uniform = resolve(study.figure("ablation-goal-selection"), {"goal_selection": "uniform"})
    rho3 = resolve(study.figure("ablation-ucb-rho"), {"ucb_rho": 3.0}, "reach_obstacle")
    runs = [
        {"id": 1, "status": "cancelled", "tags": ["study:paper"], "config": {**rho3, "seed": 2}},
        {"id": 2, "status": "queued", "tags": ["study:paper"], "config": {**uniform, "seed": 0}},
        {"id": 3, "status": "queued", "tags": ["study:paper"], "config": {**uniform, "seed": 4},
         "env_steps": 2_500},
    ]  # fmt: skip
    source = Stored(runs)
    p = progress(study, StudyRuns(study, source, [0, 1, 2, 3, 4]))
    rows = [(u["task"], u["line"], u["status"], u["seeds"]) for u in p["unfinished"]]
    assert rows == [
        ("reach_2d", "MC Dropout p=0.1 uniform", "queued", [0, 4]),
        ("reach_obstacle", "MC Dropout p=0.2 ρ=3", "cancelled", [2]),
    ]
    assert p["counts"]["cancelled"] == 1 and p["missing"] == p["total"] - 3
    assert p["missing_registered"] == 0  # seeds 0-4 only: none of the registration's
    every = progress(study, StudyRuns(study, source, list(range(10))))
    reg = study.registration.seeds if study.registration else []
    assert (
        every["missing_registered"]
        == sum(
            sum(seed in reg for seed in w.seeds) for w in wanted(study, None, range(10)).values()
        )
        > 0
    )
    # Steps left: the budget less what each run recorded, priced by the study's measured run.
    assert [u["steps_left"] for u in p["unfinished"]] == [10_000 + 7_500, 10_000]
    cost = study.cost
    assert cost is not None
    mc = cost.seconds * cost.critic_factor["mc_dropout"] / cost.critic_factor[cost.critic]
    per_step_h = mc / cost.steps * cost.cores / 3600
    assert p["unfinished"][0]["cpu_hours_left"] == pytest.approx(17_500 * per_step_h)
    assert p["unfinished_cpu_hours"] == pytest.approx(27_500 * per_step_h)
    md = markdown(study, compute(study, source), api=None)
    assert "| reach_obstacle | MC Dropout p=0.2 ρ=3 | cancelled | 2 | 10,000 |" in md
    assert f"Left to train of the submitted runs: {27_500 * per_step_h:.1f} CPU-hours." in md


def test_the_report_says_which_code_trained_the_finished_runs() -> None:
    study = load_study("paper")
    uniform = resolve(study.figure("ablation-goal-selection"), {"goal_selection": "uniform"})
    runs = [
        {"id": i, "status": st, "tags": ["study:paper"], "config": {**uniform, "seed": i},
         "code_version": v}
        for i, st, v in [(0, "succeeded", "aaa"), (1, "succeeded", "bbb"), (2, "succeeded", "aaa"),
                         (3, "succeeded", None), (4, "queued", "ccc")]
    ]  # fmt: skip
    p = progress(study, StudyRuns(study, Stored(runs), [0, 1, 2, 3, 4]))
    assert p["code_versions"] == {"aaa": 2, "bbb": 1, "unknown": 1}  # queued runs not counted
    md = markdown(study, compute(study, Stored(runs)), api=None)
    assert "finished runs: `aaa` (2 runs), `bbb` (1 run), `unknown` (1 run)." in md


def test_a_continued_run_is_confirmatory_only_if_its_whole_lineage_started_after_the_rule(
    tmp_path: Path,
) -> None:
    """A continued run starts from its parent's checkpoint and rows: trained before the
    registering commit, it cannot count as confirmatory, whenever the continuation started."""
    study = load_study("paper")
    cfg = {**resolve(study.figure("ablation-goal-selection"), {"goal_selection": "uniform"})}
    rule = datetime(2026, 12, 20, 12, 0, tzinfo=UTC)
    before, after = "2026-12-20T11:00:00+00:00", "2026-12-20T13:00:00+00:00"
    runs = [
        {"id": 1, "status": "succeeded", "started_at": before, "continued_from": None},
        {"id": 2, "status": "succeeded", "started_at": after, "continued_from": 1},
        {"id": 3, "status": "succeeded", "started_at": after, "continued_from": None},
        {"id": 4, "status": "succeeded", "started_at": after, "continued_from": 3},
        {"id": 5, "status": "succeeded", "started_at": after, "continued_from": 99},  # not stored
    ]
    records = [{**r, "tags": ["study:paper"], "config": {**cfg, "seed": r["id"]}} for r in runs]
    study_runs = StudyRuns(study, Stored(records), list(range(10)))
    study_runs.registration = RegistrationCommit("r", "abc", rule)
    assert [study_runs.confirmatory(r) for r in records] == [False, False, True, True, False]
    # The snapshot keeps the lineage: a report rebuilt from it judges the same.
    recorded = RecordingSource(Stored(records))
    recorded.runs("study:paper")
    recorded.save(tmp_path)
    again = StudyRuns(study, CsvSource(tmp_path), list(range(10)))
    again.registration = study_runs.registration
    assert [again.confirmatory(r) for r in records] == [False, False, True, True, False]


def test_a_seed_run_twice_uses_the_later_run_and_the_report_names_the_other() -> None:
    study = load_study("paper")
    cfg = resolve(study.figure("ablation-goal-selection"), {"goal_selection": "uniform"})
    after = "2026-12-21T13:00:00+00:00"
    runs = [
        {"id": i, "status": "succeeded", "tags": ["study:paper"], "config": {**cfg, "seed": 5},
         "started_at": after}
        for i in (7, 3, 9)
    ]  # fmt: skip
    source = Stored(runs)
    rule = RegistrationCommit("r", "abc", datetime(2026, 12, 20, tzinfo=UTC))
    assert StudyRuns(study, source, [5]).of({**cfg})[5]["id"] == 9
    result = compute(study, source, registration=rule)
    assert result["registration"]["runs"]["superseded"] == [3, 7]
    md = markdown(study, result, api=None)
    assert "2 finished run(s) share a config and seed with a later finished run" in md
    assert "are not used (the later one is, whatever either result): 3, 7." in md


class Timed(Stored):
    """Stored runs whose last episodes give their training seconds."""

    def __init__(self, runs: list[dict[str, Any]], seconds: dict[int, float]) -> None:
        super().__init__(runs)
        self._seconds = seconds

    def wall_time(self, run_id: int) -> float | None:
        return self._seconds.get(run_id)


def test_the_eta_prices_runs_by_training_time_not_by_start_to_finish() -> None:
    """A run requeued for hours (or trained across sessions) has a long start-to-finish; the
    ETA reads its training seconds, from the newest three finished runs of the line."""
    study = load_study("paper")
    cfg = resolve(study.figure("ablation-goal-selection"), {"goal_selection": "uniform"})
    day = {"started_at": "2026-12-20T00:00:00+00:00", "finished_at": "2026-12-21T00:00:00+00:00"}
    runs = [
        {"id": i + 1, "status": "succeeded", "tags": ["study:paper"], "env_steps": 10_000,
         "config": {**cfg, "seed": i}, **day}
        for i in range(4)
    ] + [{"id": 9, "status": "running", "tags": ["study:paper"], "env_steps": 4_000,
          "config": {**cfg, "seed": 4}}]  # fmt: skip
    seconds = {1: 1_000.0, 2: 200.0, 3: 300.0, 4: 100.0}  # the oldest is not read
    p = progress(study, StudyRuns(study, Timed(runs, seconds), [0, 1, 2, 3, 4]))
    assert p["eta_seconds"] == pytest.approx(statistics.median([0.01, 0.03, 0.02]) * 6_000)
