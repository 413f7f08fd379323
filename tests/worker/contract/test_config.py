"""The config model rejects bad input before any training starts, naming the field."""

import math

import pytest
from pydantic import ValidationError

from worker.contract.config import (
    CRITICS,
    OBSTACLE_TASKS,
    PLANAR_TASKS,
    TASKS,
    UCB_CRITICS,
    UNCERTAIN_CRITICS,
    TrainConfig,
)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"task": "walk"}, "task"),
        ({"critic": "gp"}, "critic"),
        ({"dropout": 0.0}, "dropout"),
        ({"dropout": 1.0}, "dropout"),
        ({"dropout": math.nan}, "dropout"),
        ({"ucb_rho": -0.1, "critic": "mc_dropout"}, "ucb_rho"),
        ({"ucb_rho": 0.5, "critic": "nn"}, "ucb_rho"),
        ({"ucb_rho": 0.5, "critic": "ensemble"}, "ucb_rho"),
        ({"steps": 0}, "steps"),
        ({"steps": -5}, "steps"),
        ({"n_candidates": 0}, "n_candidates"),
        ({"grid_size": 100_000}, "grid_size"),
        ({"goal_selection": "argmax", "critic": "nn"}, "goal_selection"),
        ({"unknown_field": 1}, "unknown_field"),
    ],
)
def test_bad_values_name_their_field(kwargs: dict, field: str) -> None:
    with pytest.raises(ValidationError) as info:
        TrainConfig(**kwargs)
    assert [e["loc"] for e in info.value.errors()] == [(field,)]


def test_rho_with_wrong_critic_says_why() -> None:
    with pytest.raises(
        ValidationError, match=r"eq\. 11 applies to mc_dropout and concrete_dropout"
    ):
        TrainConfig(critic="ensemble", ucb_rho=1.0)


def test_nn_defaults_to_uniform_goals_and_round_trips() -> None:
    cfg = TrainConfig(critic="nn")
    assert cfg.goal_selection == "uniform"
    again = TrainConfig(**cfg.model_dump())
    assert again == cfg
    assert TrainConfig(critic="mc_dropout").goal_selection == "argmax"


def test_schema_documents_every_field() -> None:
    props = TrainConfig.model_json_schema()["properties"]
    assert set(props) == set(TrainConfig.model_fields)
    assert all(p.get("description") for p in props.values())


def test_every_field_names_a_form_group_and_real_critics_and_tasks() -> None:
    """The run form's sections and relevance hints come from this metadata (GET /api/schema)."""
    schema = TrainConfig.model_json_schema()
    groups = [g["id"] for g in schema["x-groups"]]
    assert len(groups) == len(set(groups))
    for name, prop in schema["properties"].items():
        assert prop.get("x-group") in groups, f"{name} names no form group"
        assert set(prop.get("x-critics", CRITICS)) <= set(CRITICS), name
        assert set(prop.get("x-tasks", TASKS)) <= set(TASKS), name
    # every section holds a field
    assert {p["x-group"] for p in schema["properties"].values()} == set(groups)
    assert schema["properties"]["ucb_rho"]["x-critics"] == sorted(UCB_CRITICS, key=CRITICS.index)
    assert schema["properties"]["alpha1"]["x-tasks"] == sorted(OBSTACLE_TASKS, key=TASKS.index)
    assert schema["x-task-sets"]["planar"] == sorted(PLANAR_TASKS, key=TASKS.index)
    uncertain = schema["x-critic-sets"]["uncertain"]
    assert uncertain == sorted(UNCERTAIN_CRITICS, key=CRITICS.index)
