"""Tests of worker.core.envs: Fetch tasks, the 2-D Reach, the obstacle (eq. 10), goals, rewards."""

from __future__ import annotations

import os
import warnings

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from worker.contract.config import TASKS, TrainConfig
from worker.core.envs import ENV_IDS, Task, make_task
from worker.core.envs.fetch_variants import (
    OBSTACLE_NAME,
    REACH_INITIAL_QPOS,
    REACH_KWARGS,
    FetchReachVariantEnv,
    obstacle_xml,
    write_obstacle_xml,
)

CUSTOM = ("reach_2d", "reach_obstacle", "reach_obstacle_2d")
FETCH = ("reach", "push", "slide", "pick_and_place")
#: Explicit obstacle so the tests do not depend on TrainConfig's defaults.
OBS_POS = (1.30, 0.82, 0.48)
OBS_SIZE = (0.03, 0.03, 0.08)


def cfg(task: str, **kw) -> TrainConfig:
    if task in ("reach_obstacle", "reach_obstacle_2d"):
        kw.setdefault("obstacle_pos", OBS_POS)
        kw.setdefault("obstacle_size", OBS_SIZE)
    return TrainConfig(task=task, **kw)


@pytest.fixture(scope="module")
def tasks() -> dict[str, Task]:
    made = {t: make_task(cfg(t)) for t in TASKS}
    yield made
    for t in made.values():
        t.close()


def drive(task: Task, waypoints: list[np.ndarray], steps_per_wp: int = 25) -> list[tuple]:
    """Follow waypoints with a proportional controller; return (obs, reward, info) per step."""
    env = task.env
    obs = task.set_goal(waypoints[-1])
    out = []
    for wp in waypoints:
        for _ in range(steps_per_wp):
            a = np.zeros(4, dtype=np.float32)
            a[:3] = np.clip((wp - obs["achieved_goal"]) * 20.0, -1, 1)
            obs, r, term, _, info = env.step(a)
            out.append((obs, r, info))
            assert not term
    return out


# --- construction and the stock environments --------------------------------------------


def test_every_task_builds_with_its_horizon(tasks: dict[str, Task]) -> None:
    for name, task in tasks.items():
        assert task.env.spec.id == ENV_IDS[name]
        assert task.max_steps == (100 if name.startswith("reach_obstacle") else 50)
        assert task.env.spec.max_episode_steps == task.max_steps
        assert task.planar == name.endswith("2d")
        assert (task.obstacle is not None) == name.startswith("reach_obstacle")
        assert task.env.action_space.shape == (4,)
        obs, _ = task.env.reset()
        assert set(obs) == {"observation", "achieved_goal", "desired_goal"}
        assert task.goal_low.shape == task.goal_high.shape == (3,)
        assert np.all(task.goal_low <= task.goal_high)


def test_variant_uses_reach_parameters() -> None:
    stock = gym.make("FetchReach-v4").unwrapped
    mine = FetchReachVariantEnv()
    for key, value in REACH_KWARGS.items():
        if key != "n_substeps":
            assert np.all(getattr(stock, key) == value), key
    assert stock.n_substeps == mine.n_substeps == REACH_KWARGS["n_substeps"]
    assert stock.fullpath == mine.fullpath
    np.testing.assert_array_equal(stock.initial_gripper_xpos, mine.initial_gripper_xpos)
    np.testing.assert_array_equal(stock.initial_qpos, mine.initial_qpos)
    assert set(REACH_INITIAL_QPOS) <= set(stock._model_names.joint_names)
    stock.close()
    mine.close()


def test_obstacle_env_has_stock_dynamics_when_out_of_reach() -> None:
    """Stepping sub-step by sub-step (for the contact scan) must not change the physics."""
    stock = gym.make("FetchReach-v4")
    far = FetchReachVariantEnv(obstacle_pos=(1.9, 1.4, 0.05), obstacle_size=(0.03, 0.03, 0.03))
    o1, _ = stock.reset(seed=3)
    o2, _ = far.reset(seed=3)
    rng = np.random.default_rng(0)
    for _ in range(40):
        a = rng.uniform(-1, 1, 4).astype(np.float32)
        o1, r1, *_ = stock.step(a)
        o2, r2, _, _, info = far.step(a)
        for k in o1:  # bit for bit (sub-stepping, fast observations, fast callback)
            np.testing.assert_array_equal(o1[k], o2[k])
        assert r1 == r2
        assert info["collision"] is False
    stock.close()
    far.close()


def test_fast_observations_equal_the_stock_ones() -> None:
    from gymnasium_robotics.envs.fetch.fetch_env import MujocoFetchEnv

    env = FetchReachVariantEnv(planar=True)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(30):
        env.step(rng.uniform(-1, 1, 4).astype(np.float32))
        ours = env.generate_mujoco_observations()
        stock = MujocoFetchEnv.generate_mujoco_observations(env)
        assert len(ours) == len(stock)
        for a, b in zip(ours, stock, strict=True):
            assert a.shape == b.shape
            np.testing.assert_array_equal(a, b)
        assert np.any(ours[7] != 0)  # the gripper is moving: velocities are compared too
    env.close()


# --- gymnasium's env checker ----------------------------------------------------------------

_BENIGN = (
    "is different from the unwrapped version",  # gym.make's wrappers
    "observation space minimum value is -infinity",  # Fetch's unbounded Box spaces
    "observation space maximum value is infinity",
)


@pytest.mark.parametrize("name", CUSTOM)
@pytest.mark.parametrize("unwrapped", [False, True])
def test_check_env(name: str, unwrapped: bool) -> None:
    task = make_task(cfg(name))
    env = task.env.unwrapped if unwrapped else task.env
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, skip_render_check=True)
    unexpected = [str(w.message) for w in caught if not any(b in str(w.message) for b in _BENIGN)]
    assert not unexpected, unexpected
    task.close()


# --- goal sampling --------------------------------------------------------------------------


@pytest.mark.parametrize("name", TASKS)
def test_sample_goals_replicates_env_sample_goal_exactly(tasks: dict[str, Task], name: str) -> None:
    """With equal generator states, one vectorised draw equals the env's own ``_sample_goal``."""
    u = tasks[name].env.unwrapped
    saved = u.np_random
    try:
        for seed in range(300):
            u.np_random = np.random.default_rng(seed)
            expected = u._sample_goal()
            got = tasks[name].sample_goals(1, np.random.default_rng(seed))
            np.testing.assert_array_equal(got[0], expected)
    finally:
        u.np_random = saved


def _ks(a: np.ndarray, b: np.ndarray) -> float:
    """Two-sample Kolmogorov-Smirnov statistic."""
    grid = np.sort(np.concatenate([a, b]))
    fa = np.searchsorted(np.sort(a), grid, side="right") / len(a)
    fb = np.searchsorted(np.sort(b), grid, side="right") / len(b)
    return float(np.abs(fa - fb).max())


@pytest.mark.parametrize("name", TASKS)
def test_sample_goals_matches_env_distribution(tasks: dict[str, Task], name: str) -> None:
    task = tasks[name]
    u = task.env.unwrapped
    n = 4000
    saved = u.np_random
    u.np_random = np.random.default_rng(12345)
    env_goals = np.array([u._sample_goal() for _ in range(n)])
    u.np_random = saved
    ours = task.sample_goals(n, np.random.default_rng(54321))
    assert ours.shape == (n, 3)
    # same support: inside the declared goal region, and filling it
    for g in (ours, env_goals):
        assert np.all(g >= task.goal_low - 1e-12) and np.all(g <= task.goal_high + 1e-12)
        np.testing.assert_allclose(g.min(0), task.goal_low, atol=0.01)
        np.testing.assert_allclose(g.max(0), task.goal_high, atol=0.01)
    # same distribution per coordinate (KS at alpha = 0.001: 1.95 sqrt(2 / n))
    crit = 1.95 * np.sqrt(2 / n)
    for dim in range(3):
        assert _ks(ours[:, dim], env_goals[:, dim]) < crit, dim
    if name == "pick_and_place":
        h = u.height_offset
        assert abs(np.mean(ours[:, 2] > h) - 0.5) < 0.03
        assert abs(np.mean(env_goals[:, 2] > h) - np.mean(ours[:, 2] > h)) < 0.04


def test_goal_regions_follow_the_env(tasks: dict[str, Task]) -> None:
    reach = tasks["reach"].env.unwrapped
    c = reach.initial_gripper_xpos
    np.testing.assert_allclose(tasks["reach"].goal_low, c - 0.15)
    np.testing.assert_allclose(tasks["reach"].goal_high, c + 0.15)
    slide = tasks["slide"].env.unwrapped
    np.testing.assert_allclose(
        tasks["slide"].goal_low[:2], slide.initial_gripper_xpos[:2] + np.array([0.1, -0.3])
    )
    assert tasks["slide"].goal_low[2] == tasks["slide"].goal_high[2] == slide.height_offset
    pnp = tasks["pick_and_place"]
    assert pnp.goal_high[2] == pytest.approx(pnp.env.unwrapped.height_offset + 0.45)
    for name in ("reach_2d", "reach_obstacle_2d"):
        t = tasks[name]
        assert t.goal_low[2] == t.goal_high[2] == t.plane_z
        assert t.plane_z == pytest.approx(c[2], abs=1e-3)  # default: initial gripper height


def test_goals_are_never_inside_the_obstacle() -> None:
    # a big box in the middle of the goal region makes rejection matter
    task = make_task(
        cfg("reach_obstacle", obstacle_pos=(1.42, 0.66, 0.46), obstacle_size=(0.05, 0.05, 0.06))
    )
    lo, hi = task.env.unwrapped.obstacle_box
    goals = task.sample_goals(5000, np.random.default_rng(0))
    inside = np.all((goals > lo) & (goals < hi), axis=1)
    assert not inside.any()
    # without rejection about 4% would be inside; the rest of the region is still covered
    assert np.all(goals.min(0) < task.goal_low + 0.01) and np.all(
        goals.max(0) > task.goal_high - 0.01
    )
    for _ in range(50):
        obs, _ = task.env.reset()
        assert not np.all((obs["desired_goal"] > lo) & (obs["desired_goal"] < hi))
    task.close()


# --- rewards ----------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ("reach", "push", "slide", "pick_and_place", "reach_2d"))
def test_reward_equals_env_compute_reward(tasks: dict[str, Task], name: str) -> None:
    task = tasks[name]
    rng = np.random.default_rng(1)
    desired = task.sample_goals(2000, rng)
    # distances spread around the 0.05 threshold
    direction = rng.normal(size=(2000, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    achieved = desired + direction * rng.uniform(0, 0.1, size=(2000, 1))
    expected = task.env.unwrapped.compute_reward(achieved, desired, None)
    got = task.reward(achieved, desired, np.ones(2000, dtype=bool))  # no obstacle: flags ignored
    assert got.dtype == np.float32 and got.shape == (2000,)
    np.testing.assert_array_equal(got, expected)
    assert 0.2 < np.mean(got == 0) < 0.8


def test_obstacle_reward_keeps_contact_penalty() -> None:
    task = make_task(cfg("reach_obstacle", alpha1=0.5, alpha2=2.0, delta=0.04))
    desired = np.zeros((4, 3))
    achieved = np.array([[0.0, 0, 0.01], [0.0, 0, 0.01], [0.1, 0, 0], [0.1, 0, 0]])
    collision = np.array([False, True, False, True])
    r = task.reward(achieved, desired, collision)
    assert r.dtype == np.float32
    np.testing.assert_array_equal(r, np.float32([0.0, -2.0, -0.5, -2.5]))
    # relabelling to a goal that is reached must keep the penalty of a stored contact
    assert task.reward(achieved[1:2], achieved[1:2], collision[1:2])[0] == -2.0
    # the env's GoalEnv interface agrees (single info dict and a batch of them)
    u = task.env.unwrapped
    assert u.compute_reward(achieved[1], desired[1], {"collision": True}) == -2.0
    infos = np.array([{"collision": bool(c)} for c in collision])
    np.testing.assert_array_equal(u.compute_reward(achieved, desired, infos), r)
    with pytest.raises(ValueError):
        task.reward(achieved, desired, None)
    task.close()


# --- the obstacle: real MuJoCo contacts -------------------------------------------------------


@pytest.mark.parametrize("name", ("reach_obstacle", "reach_obstacle_2d"))
def test_driving_into_the_obstacle_collides(name: str) -> None:
    task = make_task(cfg(name, alpha1=1.0, alpha2=3.0))
    u = task.env.unwrapped
    obs, _ = task.env.reset()
    start = obs["achieved_goal"]
    target = np.array([OBS_POS[0], 0.88, start[2]])  # straight through the box (+y)
    steps = drive(task, [target], steps_per_wp=30)
    hits = [s for s in steps if s[2]["collision"]]
    assert len(hits) >= 5
    for obs, r, info in steps:
        assert (info["contact_force"] > 0) == info["collision"]
        far = np.linalg.norm(obs["achieved_goal"] - target) > 0.05
        assert r == pytest.approx(-1.0 * far - 3.0 * info["collision"])
        # HER's reward function reproduces the env's reward from the stored flag
        assert task.reward(obs["achieved_goal"], target, np.array(info["collision"])) == r
    assert any(r == -4.0 for _, r, _ in hits)
    # the box really stops the gripper: it stays short of the face at y = 0.79
    assert max(s[0]["achieved_goal"][1] for s in steps) < 0.79
    # and MuJoCo reports a contact between the obstacle geom and a robot geom
    oid = mujoco.mj_name2id(u.model, mujoco.mjtObj.mjOBJ_GEOM, OBSTACLE_NAME)
    base = mujoco.mj_name2id(u.model, mujoco.mjtObj.mjOBJ_BODY, "robot0:base_link")
    pairs = u.data.contact.geom[: u.data.ncon]
    others = [g2 if g1 == oid else g1 for g1, g2 in pairs if oid in (g1, g2)]
    assert others and all(u.model.body_rootid[u.model.geom_bodyid[g]] == base for g in others)
    task.close()


def test_going_around_the_obstacle_is_safe() -> None:
    task = make_task(cfg("reach_obstacle_2d"))
    obs, _ = task.env.reset()
    z = obs["achieved_goal"][2]
    goal = np.array([1.30, 0.89, z])  # behind the box
    waypoints = [np.array([1.40, 0.75, z]), np.array([1.40, 0.89, z]), goal]
    steps = drive(task, waypoints, steps_per_wp=33)  # 99 steps
    assert not any(info["collision"] for _, _, info in steps)
    assert all(info["contact_force"] == 0.0 for _, _, info in steps)
    assert steps[-1][2]["is_success"] == 1.0
    assert steps[-1][1] == 0.0
    _, _, term, trunc, info = task.env.step(np.zeros(4, dtype=np.float32))  # step 100
    assert trunc and not term
    assert info["is_safe_success"] == 1.0
    assert all("is_safe_success" not in s[2] for s in steps)
    task.close()


def test_safe_success_is_lost_after_a_collision() -> None:
    task = make_task(cfg("reach_obstacle_2d"))
    obs, _ = task.env.reset()
    z = obs["achieved_goal"][2]
    hit = drive(task, [np.array([1.30, 0.88, z])], steps_per_wp=20)
    assert any(info["collision"] for _, _, info in hit)
    # then reach a goal in free space and stay there until the end
    goal = np.array([1.42, 0.70, z])
    rest = drive(task, [np.array([1.42, 0.75, z]), goal], steps_per_wp=40)
    obs, _, info = rest[-1]
    assert info["is_success"] == 1.0 and not info["collision"]
    assert info["is_safe_success"] == 0.0
    task.close()


@pytest.mark.slow
def test_contacts_within_a_step_are_not_missed() -> None:
    """Grazing passes along the box face touch it only in some of a step's 20 sub-steps."""
    task = make_task(cfg("reach_obstacle_2d"))
    u = task.env.unwrapped
    only_within = 0
    for y in np.arange(0.770, 0.786, 0.001):
        obs, _ = task.env.reset()
        z = obs["achieved_goal"][2]
        drive(task, [np.array([1.20, 0.749, z]), np.array([1.20, y, z])], steps_per_wp=8)
        obs = u._get_obs()
        for _ in range(8):  # full speed along +x, past the face y = 0.79
            a = np.zeros(4, dtype=np.float32)
            a[:3] = np.clip((np.array([1.45, y, z]) - obs["achieved_goal"]) * 100, -1, 1)
            obs, _, _, _, info = task.env.step(a)
            at_end = u._obstacle_force() > 0  # contact in the step's last sub-step
            assert info["collision"] or not at_end
            only_within += info["collision"] and not at_end
    assert only_within > 0
    task.close()


def test_bad_obstacles_are_rejected() -> None:
    with pytest.raises(ValueError, match="start pose"):
        make_task(cfg("reach_obstacle", obstacle_pos=(1.34, 0.76, 0.50)))
    with pytest.raises(ValueError, match="plane"):
        make_task(
            cfg(
                "reach_obstacle_2d",
                obstacle_pos=(1.30, 0.82, 0.45),
                obstacle_size=(0.03, 0.03, 0.04),
            )
        )


def test_obstacle_xml_is_a_real_collider(tmp_path) -> None:
    text = obstacle_xml(OBS_POS, OBS_SIZE)
    assert 'contype="1"' in text and 'conaffinity="1"' in text
    path = write_obstacle_xml(OBS_POS, OBS_SIZE)
    assert write_obstacle_xml(OBS_POS, OBS_SIZE) == path  # content-addressed cache
    cwd = os.getcwd()
    os.chdir(tmp_path)  # loads from anywhere: includes and asset dirs are absolute
    try:
        model = mujoco.MjModel.from_xml_path(path)
    finally:
        os.chdir(cwd)
    gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, OBSTACLE_NAME)
    assert gid >= 0
    assert model.geom_contype[gid] == 1 and model.geom_conaffinity[gid] == 1
    np.testing.assert_allclose(model.geom_size[gid], OBS_SIZE)
    np.testing.assert_allclose(model.body_pos[model.geom_bodyid[gid]], OBS_POS)


def test_obstacle_footprint(tasks: dict[str, Task]) -> None:
    for name in ("reach_obstacle", "reach_obstacle_2d"):
        np.testing.assert_allclose(tasks[name].obstacle, [1.27, 1.33, 0.79, 0.85])
        # inside the goal region, near but clear of the start position
        t = tasks[name]
        x0, x1, y0, y1 = t.obstacle
        assert t.goal_low[0] < x0 < x1 < t.goal_high[0] and t.goal_low[1] < y0 < y1 < t.goal_high[1]
        start = t.env.unwrapped.initial_gripper_xpos
        assert not (x0 <= start[0] <= x1 and y0 <= start[1] <= y1)


# --- the 2-D task -------------------------------------------------------------------------------


@pytest.mark.parametrize("height", [None, 0.60])
def test_reach_2d_keeps_z_on_the_plane(height: float | None) -> None:
    task = make_task(cfg("reach_2d", planar_height=height))
    plane = task.plane_z
    if height is not None:
        assert plane == height
    rng = np.random.default_rng(0)
    worst = 0.0
    for _ in range(3):
        obs, _ = task.env.reset()
        assert obs["desired_goal"][2] == plane
        worst = max(worst, abs(obs["achieved_goal"][2] - plane))
        for _ in range(task.max_steps):
            a = rng.uniform(-1, 1, 4).astype(np.float32)
            a[2] = 1.0 if rng.random() < 0.5 else -1.0  # full z commands are ignored
            obs, *_ = task.env.step(a)
            worst = max(worst, abs(obs["achieved_goal"][2] - plane))
    assert worst < 1e-3, worst
    # the gripper still moves in the plane
    assert np.ptp(task.sample_goals(100, rng)[:, 2]) == 0.0
    task.close()


# --- set_goal and determinism ---------------------------------------------------------------------


@pytest.mark.parametrize("name", ("reach", "push", "reach_2d", "reach_obstacle_2d"))
def test_set_goal_changes_desired_goal(tasks: dict[str, Task], name: str) -> None:
    task = tasks[name]
    obs, _ = task.env.reset()
    goal = task.sample_goals(1, np.random.default_rng(7))[0]
    assert not np.allclose(obs["desired_goal"], goal)
    new = task.set_goal(goal)
    np.testing.assert_array_equal(new["desired_goal"], goal)
    np.testing.assert_array_equal(new["achieved_goal"], obs["achieved_goal"])
    np.testing.assert_array_equal(new["observation"], obs["observation"])
    u = task.env.unwrapped
    sid = mujoco.mj_name2id(u.model, mujoco.mjtObj.mjOBJ_SITE, "target0")
    np.testing.assert_allclose(u.data.site_xpos[sid], goal, atol=1e-9)  # rendered target moved
    goal[0] += 1.0  # set_goal copies: mutating the caller's array must not matter
    np.testing.assert_array_equal(u.goal, new["desired_goal"])
    # the episode now pursues the new goal
    obs2, r, *_ = task.env.step(np.zeros(4, dtype=np.float32))
    np.testing.assert_array_equal(obs2["desired_goal"], new["desired_goal"])
    assert r == task.reward(obs2["achieved_goal"], new["desired_goal"], np.array(False))


def _rollout(task: Task, episodes: int = 3, steps: int = 10) -> np.ndarray:
    rng = np.random.default_rng(0)
    trace = []
    for _ in range(episodes):
        obs, _ = task.env.reset()  # unseeded: continues the seeded stream
        trace.append(obs["desired_goal"])
        for _ in range(steps):
            obs, r, *_ = task.env.step(rng.uniform(-1, 1, 4).astype(np.float32))
            trace.append(np.concatenate([obs["observation"], [r]]))
    return np.concatenate(trace)


@pytest.mark.slow
@pytest.mark.parametrize("name", ("reach", "push", "reach_2d", "reach_obstacle"))
def test_seeding_is_deterministic(name: str) -> None:
    a, b, c = (
        make_task(cfg(name, seed=5)),
        make_task(cfg(name, seed=5)),
        make_task(cfg(name, seed=6)),
    )
    ta, tb, tc = _rollout(a), _rollout(b), _rollout(c)
    np.testing.assert_array_equal(ta, tb)
    assert ta.shape == tc.shape and not np.array_equal(ta, tc)
    # an explicit reset(seed) restarts the same stream
    a.env.reset(seed=5)
    np.testing.assert_array_equal(_rollout(a), tb)
    np.testing.assert_array_equal(a.env.action_space.sample(), b.env.action_space.sample())
    for t in (a, b, c):
        t.close()
