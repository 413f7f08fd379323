"""The study files validate, and a broken one is refused with the place named."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from worker.study.load import load_study, parse_study
from worker.study.model import STUDIES_DIR, StudyError
from worker.study.select import (
    QueuedRun,
    Submission,
    distinguishing,
    group_runs,
    normalize,
    parse_seeds,
    parse_where,
    plan,
    queue_order,
    resolve,
    wanted,
)

LONG = {"push", "slide", "pick_and_place"}


def test_paper_study_validates_and_dedupes_its_configs() -> None:
    study = load_study("paper")
    w = wanted(study)
    # 26 Reach-family configs (what the study server runs) + 3 x 7 long-task configs + Push's
    # per-row mask check and its uniform-goal control.
    assert len(w) == 49
    assert sum(1 for x in w.values() if x.config["task"] not in LONG) == 26
    # Fig. 3b's MC Dropout line is the argmax line of the goal-selection ablation: one config.
    fig3b, abl = study.figure("fig3b"), study.figure("ablation-goal-selection")
    mc = resolve(fig3b, {"critic": "mc_dropout"}, "reach_2d")
    assert resolve(abl, {"goal_selection": "argmax"}, "reach_2d") == mc
    assert set(w[next(k for k in w if w[k].config == mc)].figures) >= {"fig3a", "fig3b"}


@pytest.mark.parametrize("path", sorted(STUDIES_DIR.glob("*.toml")), ids=lambda p: p.stem)
def test_every_study_file_validates(path: Path) -> None:
    load_study(path)


def _paper() -> dict:
    return tomllib.loads((STUDIES_DIR / "paper.toml").read_text())


def test_unknown_field_is_named() -> None:
    data = _paper()
    data["figures"][1]["lines"][0] = {"critc": "nn"}
    with pytest.raises(StudyError, match="'critc' is not a TrainConfig field"):
        parse_study(data)


def test_ambiguous_line_is_refused() -> None:
    data = _paper()
    fig5a = next(f for f in data["figures"] if f["id"] == "fig5a")
    fig5a["sweeps"].append(
        {
            "base": {"task": "reach_obstacle_2d", "steps": 10000, "critic": "mc_dropout"},
            "grid": {"dropout": [0.2], "ucb_rho": [3.0]},
        }
    )
    fig5a["rows"][0] = {"critic": "mc_dropout", "dropout": 0.2, "alpha2": 1.0}
    with pytest.raises(StudyError, match=r"selects 2 configs \(they differ in ucb_rho\)"):
        parse_study(data)


def test_budget_mismatch_is_refused() -> None:
    data = _paper()
    data["figures"][1]["sweeps"][0]["base"]["steps"] = 5000
    with pytest.raises(StudyError, match="runs 5000 steps, the figure's budget is 10000"):
        parse_study(data)


def test_invalid_combination_names_the_field() -> None:
    data = _paper()
    data["figures"][1]["sweeps"][0]["base"]["ucb_rho"] = 1.0  # nn has no eq. 11
    with pytest.raises(StudyError, match="ucb_rho"):
        parse_study(data)


def test_plan_skips_stored_seeds_and_tags_every_figure() -> None:
    study = load_study("paper")
    mc = resolve(study.figure("fig3b"), {"critic": "mc_dropout"}, "reach_2d")
    # A run stored by an older client: a field this version does not know, defaults omitted.
    stored_cfg = {
        "task": "reach_2d",
        "critic": "mc_dropout",
        "steps": 10000,
        "seed": 3,
        "retired_field": 1,
    }
    runs = [
        {"id": 7, "status": "succeeded", "tags": ["study:paper"], "config": stored_cfg},
        {"id": 8, "status": "queued", "tags": ["other"], "config": {**stored_cfg, "seed": 4}},
    ]
    assert normalize(stored_cfg) == mc
    subs = plan(study, group_runs(study, runs), only=["fig3b"])
    by_critic = {s.config["critic"]: s for s in subs}
    # Seed 4's run is not the study's; 5-9 are the registration's fresh seeds.
    assert by_critic["mc_dropout"].seeds == [0, 1, 2, 4, 5, 6, 7, 8, 9]
    assert "figure:ablation-goal-selection" in by_critic["mc_dropout"].tags
    assert by_critic["mc_dropout"].tags[0] == "study:paper"
    assert len(subs) == 3


def test_plan_continues_a_succeeded_run_at_a_smaller_budget() -> None:
    """Raising a figure's budget continues each seed's shorter run instead of starting over."""
    data = _paper()
    fig4 = next(f for f in data["figures"] if f["id"] == "fig4")
    del fig4["sweeps"][2]["seeds"]  # push / nn at the study's seeds
    study = parse_study(data)
    push = resolve(study.figure("fig4"), {"critic": "nn"}, "push")
    short = {**push, "steps": push["steps"] // 2}
    tags = ["study:paper"]
    runs = [
        {"id": 1, "status": "succeeded", "checkpoint_episode": 60, "config": {**short, "seed": 0}},
        {"id": 2, "status": "succeeded", "checkpoint_episode": 90,
         "config": {**short, "steps": short["steps"] + 5000, "seed": 0}},  # the longest wins
        {"id": 3, "status": "failed", "checkpoint_episode": 60, "config": {**short, "seed": 1}},
        {"id": 4, "status": "succeeded", "checkpoint_episode": None,
         "config": {**short, "seed": 2}},
        {"id": 5, "status": "succeeded", "checkpoint_episode": 60,
         "config": {**short, "steps": push["steps"] * 2, "seed": 3}},  # longer: not a shorter run
        {"id": 6, "status": "succeeded", "checkpoint_episode": 60,
         "config": {**short, "dropout": 0.3, "critic": "mc_dropout", "seed": 4}},
    ]  # fmt: skip
    runs = [{**r, "tags": tags} for r in runs]
    where = parse_where("task=push,critic=nn")
    (sub,) = plan(study, group_runs(study, runs), ["fig4"], [0, 1, 2, 3, 4], where)
    assert sub.continues == {0: 2} and sub.seeds == [1, 2, 3, 4]
    assert sub.continue_body() == {"steps": push["steps"], "tags": sub.tags}
    (fresh,) = plan(study, group_runs(study, runs), ["fig4"], [0, 1], where, fresh=True)
    assert fresh.continues == {} and fresh.seeds == [0, 1]


def test_where_keeps_the_configs_with_those_values() -> None:
    study = load_study("paper")
    push = wanted(study, ["fig4"], where=parse_where("task=push,critic=mc_dropout,dropout=0.2"))
    (only,) = push.values()
    assert (only.config["task"], only.config["critic"], only.config["dropout"]) == (
        "push",
        "mc_dropout",
        0.2,
    )
    assert len(wanted(study, ["fig4"], where=parse_where("task=push"))) == 7
    # --seeds narrows the seeds a sweep registers: Push NN, MC p=0.2 and the Ensemble.
    subs = plan(study, group_runs(study, []), ["fig4"], [5, 6, 7], parse_where("task=push"))
    assert sorted(s.config["critic"] for s in subs) == ["ensemble", "mc_dropout", "nn"]
    assert all(s.config["task"] == "push" and s.seeds == [5, 6, 7] for s in subs)
    with pytest.raises(StudyError, match="--where task=pussh: selects none"):
        wanted(study, where=parse_where("task=pussh"))
    with pytest.raises(StudyError, match="'colour' is not a config field"):
        parse_where("colour=red")
    with pytest.raises(StudyError, match="'task' is not key=value"):
        parse_where("task")


def test_sweep_seeds_say_what_runs_and_an_empty_list_only_draws() -> None:
    study = load_study("paper")
    subs = plan(study, group_runs(study, []), ["fig4"], where=parse_where("task=pick_and_place"))
    (pilot,) = subs  # the 1-seed NN pilot; the other lines are drawn, not run
    assert pilot.config["critic"] == "nn" and pilot.seeds == [5]
    assert not plan(study, group_runs(study, []), ["fig4"], where=parse_where("task=slide"))
    push = {s.config["critic"]: s.seeds for s in plan(study, group_runs(study, []), ["fig4"],
            where=parse_where("task=push"))}  # fmt: skip
    assert push == {"nn": [0, 5, 6, 7, 8, 9], "mc_dropout": [5, 6, 7, 8, 9], "ensemble": [5, 6, 7]}
    # An explicit --seeds replaces the study's seeds where a sweep names none (Reach).
    reach = plan(study, group_runs(study, []), ["fig3b"], [10, 11])
    assert all(s.seeds == [10, 11] for s in reach) and len(reach) == 3


def test_queue_order_queues_seed_by_seed_within_a_budget() -> None:
    """Push's NN, MC and Ensemble lines queue as pairs (seed 5 of each, then seed 6, ...);
    budgets stay apart in the study's order; a continuation takes its seed's place."""
    study = load_study("paper")
    subs = plan(study, group_runs(study, []), ["fig4"], [5, 6, 7])
    order = [(q.sub.config["task"], q.sub.config["critic"], q.seed) for q in queue_order(subs)]
    assert len(order) == sum(len(s.seeds) for s in subs)
    push = [o for o in order if o[0] == "push"]
    assert push == [("push", c, s) for s in (5, 6, 7) for c in ("nn", "mc_dropout", "ensemble")]
    tasks = [t for t, _, _ in order]
    assert tasks == sorted(tasks, key=tasks.index)  # each task's runs together
    assert tasks[0] == subs[0].config["task"]
    (nn,) = (s for s in subs if s.config["task"] == "push" and s.config["critic"] == "nn")
    nn.seeds.remove(6)
    nn.continues[6] = 41
    redone = [(q.sub.config["task"], q.sub.config["critic"], q.seed, q.continues)
              for q in queue_order(subs) if q.sub.config["task"] == "push"]  # fmt: skip
    assert redone[3:6] == [("push", "nn", 6, 41), ("push", "mc_dropout", 6, None),
                           ("push", "ensemble", 6, None)]  # fmt: skip
    assert queue_order(subs)[0].body()["seeds"] == [queue_order(subs)[0].seed]


def test_queued_runs_are_named_by_what_sets_them_apart() -> None:
    """Configs of one task and critic get names that differ (the server's default name would
    be push/mc_dropout/s5 for all three): the fields where the study's configs of that task and
    critic differ, where a config leaves the defaults; a field no sibling varies is left out."""
    study = load_study("paper")
    subs = plan(study, group_runs(study, []), ["fig4", "deviation-learner-masks"], [5])
    names = {q.name for q in queue_order(subs) if q.sub.config["task"] == "push"}
    assert names == {
        "push/nn/s5",
        "push/ensemble/s5",
        "push/mc_dropout/dropout=0.2/s5",
        "push/mc_dropout/dropout=0.2/learner_masks=row/s5",
    }
    first = queue_order(subs)[0]
    assert first.body()["name"] == first.name and first.name.endswith("/s5")
    long = Submission({**first.sub.config, "task": "reach"}, [5], [], point={"x": "y" * 300})
    assert QueuedRun(long, 5).name == f"reach/{first.sub.config['critic']}/s5"  # within NAME_MAX
    small = {**subs[0].config, "hidden": 64, "batch_size": 64}
    assert distinguishing(small, [small]) == {}
    assert distinguishing(small, [small, subs[0].config]) == {"hidden": 64, "batch_size": 64}


def test_registration_and_measures_validate() -> None:
    study = load_study("paper")
    assert study.registration is not None and study.registration.seeds == [5, 6, 7, 8, 9]
    claims = {c.id: c for _, c in study.claims()}
    names = [m.name for m in claims["fig3b-mc-faster-early"].measure_list()]
    assert names == ["steps_to_0.5", "steps_to_0.9", "auc_first_quarter"]
    assert study.claim_seeds(claims["fig3b-mc-faster-early"]) == [5, 6, 7, 8, 9]
    assert {c.family for c in claims.values()} == {"paper", "check", "exploratory"}
    assert sum(c.family == "paper" for c in claims.values()) == 12
    data = _paper()
    data["figures"][1]["claims"][0]["statistic"] = "auc"  # both statistic and measures
    with pytest.raises(StudyError, match="give 'statistic' or 'measures'"):
        parse_study(data)
    data = _paper()
    data["figures"][1]["claims"][0]["expect"] = "differ"
    with pytest.raises(StudyError, match="'differ' is for family 'check' or 'exploratory'"):
        parse_study(data)


def test_seed_ranges() -> None:
    assert parse_seeds("0:5") == [0, 1, 2, 3, 4]
    assert parse_seeds("0:10:4") == [0, 4, 8]
    assert parse_seeds("2,7") == [2, 7]
    with pytest.raises(StudyError, match="seeds: invalid range"):
        parse_seeds("a:b")
