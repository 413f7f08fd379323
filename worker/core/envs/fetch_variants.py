"""The paper's Reach variants on gymnasium-robotics' ``FetchReach-v4``.

* **2-D Reach** (Section V-A): the gripper moves on a horizontal plane at a fixed
  height. The ``z`` component of the (still 4-D) action is ignored and the
  mocap target's ``z`` is pinned to the plane every step, so the gripper cannot
  sag or drift off it (the stock env re-centres the mocap on the gripper each
  step, which lets gravity sag accumulate: ~7 mm over 50 zero actions).
* **Reach with an obstacle** (Section V-C, the environment of El-Shamouty et al.
  [44]): a static box is added to the MuJoCo model with ``contype`` and
  ``conaffinity`` set, so MuJoCo computes real contacts between it and the
  robot. Every physics sub-step the contacts between robot geoms and the box
  are scanned and their normal forces measured with ``mujoco.mj_contactForce``;
  ``info["collision"]`` is ``max f_contact > 0`` over the step's sub-steps, and
  the reward is eq. 10:
  ``r = -alpha1 [d(x_target, x_robot) > delta] - alpha2 [max f_contact > 0]``.
  On the last step of the horizon ``info["is_safe_success"]`` tells whether the
  target is reached without any collision in the whole trajectory (the *safe
  success rate* of Fig. 5b).

Both are one class, :class:`FetchReachVariantEnv`, a subclass of
``MujocoFetchReachEnv`` built with exactly Reach's parameters, registered as
``ugarl/FetchReach2D-v0``, ``ugarl/FetchReachObstacle-v0`` and
``ugarl/FetchReachObstacle2D-v0``.
"""

from __future__ import annotations

import hashlib
import os
import re
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium.utils.ezpickle import EzPickle
from gymnasium_robotics.envs import robot_env
from gymnasium_robotics.envs.fetch.fetch_env import MujocoFetchEnv
from gymnasium_robotics.envs.fetch.reach import MujocoFetchReachEnv

from worker.core.envs.goals import sparse_reward

#: Directory of gymnasium-robotics' Fetch MJCF files (reach.xml, shared.xml, robot.xml).
FETCH_ASSETS = Path(robot_env.__file__).resolve().parent / "assets" / "fetch"
REACH_XML = FETCH_ASSETS / "reach.xml"

#: The constructor arguments of ``MujocoFetchReachEnv`` (reach.py, v4). The tests
#: check them against ``gym.make("FetchReach-v4")``.
REACH_KWARGS: dict[str, Any] = {
    "has_object": False,
    "block_gripper": True,
    "n_substeps": 20,
    "gripper_extra_height": 0.2,
    "target_in_the_air": True,
    "target_offset": 0.0,
    "obj_range": 0.15,
    "target_range": 0.15,
    "distance_threshold": 0.05,
}
REACH_INITIAL_QPOS = {"robot0:slide0": 0.4049, "robot0:slide1": 0.48, "robot0:slide2": 0.0}

OBSTACLE_NAME = "obstacle0"
#: Default obstacle (centre, half-extents), the same as ``TrainConfig``'s defaults.
DEFAULT_OBSTACLE_POS = (1.30, 0.82, 0.48)
DEFAULT_OBSTACLE_SIZE = (0.03, 0.03, 0.08)
_SETTLE_STEPS = 20  # env steps to move the gripper onto a non-default plane at setup


#: A point or half-extents in metres: a list or a [3] array.
Vec3 = Sequence[float] | np.ndarray


def obstacle_xml(pos: Vec3, size: Vec3) -> str:
    """MJCF text of reach.xml plus a static box obstacle (centre ``pos``, half-extents ``size``).

    Includes and mesh/texture directories are made absolute so the file loads
    from any directory.
    """
    src = REACH_XML.read_text()
    src = src.replace(
        'meshdir="../stls/fetch"', f'meshdir="{(FETCH_ASSETS / "../stls/fetch").resolve()}"'
    )
    src = src.replace(
        'texturedir="../textures"', f'texturedir="{(FETCH_ASSETS / "../textures").resolve()}"'
    )
    src = re.sub(
        r'<include file="([^"/][^"]*)"',
        lambda m: f'<include file="{FETCH_ASSETS / m.group(1)}"',
        src,
    )
    p = " ".join(f"{v:.6g}" for v in pos)
    s = " ".join(f"{v:.6g}" for v in size)
    body = (
        f'\t\t<body name="{OBSTACLE_NAME}" pos="{p}">\n'
        f'\t\t\t<geom name="{OBSTACLE_NAME}" type="box" size="{s}" contype="1" conaffinity="1" '
        f'condim="3" rgba="0.12 0.12 0.12 1"></geom>\n'
        f"\t\t</body>\n"
    )
    if "</worldbody>" not in src or "meshdir=" not in src:
        raise RuntimeError(f"unexpected layout of {REACH_XML}")
    return src.replace("</worldbody>", body + "\t</worldbody>", 1)


def write_obstacle_xml(
    pos: Sequence[float] | np.ndarray, size: Sequence[float] | np.ndarray
) -> str:
    """Write :func:`obstacle_xml` into a cache dir (content-addressed, atomic); return its path."""
    text = obstacle_xml(pos, size)
    digest = hashlib.sha1(text.encode()).hexdigest()[:16]
    root = (
        Path(os.environ.get("UGARL_CACHE", Path(tempfile.gettempdir()) / "ugarl-cache")) / "fetch"
    )
    root.mkdir(parents=True, exist_ok=True)
    path = root / f"reach_obstacle_{digest}.xml"
    if not path.exists():
        fd, tmp = tempfile.mkstemp(dir=root, suffix=".xml.tmp")
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    return str(path)


class FetchReachVariantEnv(MujocoFetchReachEnv):
    """FetchReach-v4 on a horizontal plane and/or with a box obstacle (paper V-A, V-C).

    Args:
        planar: constrain the gripper to the plane ``z = planar_height`` (2-D task).
        planar_height: z of the plane; ``None`` = the initial gripper height.
        obstacle_pos: centre of the box obstacle in world coordinates; ``None`` = no obstacle.
        obstacle_size: half-extents of the box.
        alpha1, alpha2, delta: eq. 10's coefficients and success threshold (obstacle only;
            without an obstacle the stock Reach reward and 0.05 m threshold apply).
        horizon: episode length T, used for ``info["is_safe_success"]`` on the last step.
    """

    #: set by the Fetch base class at reset (the start of the gripper); re-read for 2-D tasks
    initial_gripper_xpos: np.ndarray

    def __init__(
        self,
        planar: bool = False,
        planar_height: float | None = None,
        obstacle_pos: Sequence[float] | None = None,
        obstacle_size: Sequence[float] = DEFAULT_OBSTACLE_SIZE,
        alpha1: float = 1.0,
        alpha2: float = 1.0,
        delta: float = 0.05,
        horizon: int = 50,
        reward_type: str = "sparse",
        **kwargs: Any,
    ) -> None:
        if reward_type != "sparse":
            raise ValueError("only the sparse reward is supported")
        self.planar = bool(planar)
        self._planar_height = planar_height
        self.has_obstacle = obstacle_pos is not None
        self.alpha1, self.alpha2, self.delta = float(alpha1), float(alpha2), float(delta)
        self.horizon = int(horizon)
        self.obstacle_box: tuple[np.ndarray, np.ndarray] | None = None
        self.plane_z: float | None = None
        self._mocap_z = 0.0
        model_path = str(REACH_XML)
        params = dict(REACH_KWARGS)
        if self.has_obstacle:
            pos = np.asarray(obstacle_pos, dtype=np.float64).reshape(3)
            size = np.asarray(obstacle_size, dtype=np.float64).reshape(3)
            if np.any(size <= 0):
                raise ValueError(f"obstacle_size must be positive, got {size}")
            self.obstacle_box = (pos - size, pos + size)
            model_path = write_obstacle_xml(pos, size)
            params["distance_threshold"] = self.delta
        self._t = 0
        self._collided = False
        self._force = np.zeros(6)
        self._step_force = 0.0
        MujocoFetchEnv.__init__(
            self,
            model_path=model_path,
            initial_qpos=dict(REACH_INITIAL_QPOS),
            reward_type=reward_type,
            **params,
            **kwargs,
        )
        EzPickle.__init__(
            self,
            planar=planar,
            planar_height=planar_height,
            obstacle_pos=obstacle_pos,
            obstacle_size=obstacle_size,
            alpha1=alpha1,
            alpha2=alpha2,
            delta=delta,
            horizon=horizon,
            reward_type=reward_type,
            **kwargs,
        )
        if self.has_obstacle:
            self._check_start_clear()

    # -- setup -----------------------------------------------------------------
    def _env_setup(self, initial_qpos: dict) -> None:
        m = self.model
        self._init_fast_obs()
        super()._env_setup(initial_qpos)
        if self.has_obstacle:
            self._obstacle_geom = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, OBSTACLE_NAME)
            base = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "robot0:base_link")
            #: geoms that belong to the robot (bodies in the tree rooted at base_link)
            self._robot_geom = m.body_rootid[m.geom_bodyid] == base
        if self.planar:
            d = self.data
            # mocap-to-grip offset at equilibrium (includes the weld's gravity sag)
            offset = d.mocap_pos[0, 2] - self.initial_gripper_xpos[2]
            if self._planar_height is not None:
                d.mocap_pos[0, 2] = self._planar_height + offset
                for _ in range(_SETTLE_STEPS):
                    mujoco.mj_step(m, d, nstep=self.n_substeps)
                self.initial_gripper_xpos = self._utils.get_site_xpos(m, d, "robot0:grip").copy()
                offset = d.mocap_pos[0, 2] - self.initial_gripper_xpos[2]
                self.plane_z = float(self._planar_height)
            else:
                self.plane_z = float(self.initial_gripper_xpos[2])
            self._mocap_z = float(self.plane_z + offset)

    def _init_fast_obs(self) -> None:
        """Addresses for :meth:`generate_mujoco_observations` (resolved once, not per step)."""
        m = self.model
        self._grip_site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "robot0:grip")
        robot_joints = [n for n in self._model_names.joint_names if n.startswith("robot")]
        fingers = [self._model_names.joint_name2id[n] for n in robot_joints[-2:]]
        assert all(
            m.jnt_type[j] in (mujoco.mjtJoint.mjJNT_SLIDE, mujoco.mjtJoint.mjJNT_HINGE)
            for j in fingers
        )
        self._finger_qpos = np.array([m.jnt_qposadr[j] for j in fingers])
        self._finger_qvel = np.array([m.jnt_dofadr[j] for j in fingers])
        self._jacp = np.zeros((3, m.nv))
        self._empty = np.zeros(0)

    def _check_start_clear(self) -> None:
        """Refuse obstacles that touch the robot in its start pose."""
        m, d, k = self.model, self.data, self._obstacle_geom
        mujoco.mj_forward(m, d)
        touching = [
            i
            for i, (g1, g2) in enumerate(d.contact.geom[: d.ncon])
            if k in (g1, g2) and self._robot_geom[g2 if g1 == k else g1]
        ]
        if touching:
            assert self.obstacle_box is not None  # contacts with the obstacle: it exists
            lo, hi = self.obstacle_box
            raise ValueError(
                f"obstacle_pos/obstacle_size: the box {lo.round(3)}..{hi.round(3)} "
                "touches the robot in its start pose"
            )

    # -- observations (the stock ones, without per-step name lookups) -------------
    def generate_mujoco_observations(self) -> tuple[np.ndarray, ...]:
        """Bit-identical to ``MujocoFetchEnv.generate_mujoco_observations`` for Reach.

        The stock version resolves 30 joint names and builds a Jacobian per step
        (a large share of a step); here the addresses are precomputed.
        """
        m, d = self.model, self.data
        dt = self.n_substeps * m.opt.timestep
        grip_pos = d.site_xpos[self._grip_site]
        mujoco.mj_jacSite(m, d, self._jacp, None, self._grip_site)
        grip_velp = (self._jacp @ d.qvel) * dt
        gripper_state = d.qpos[self._finger_qpos]
        gripper_vel = d.qvel[self._finger_qvel] * dt
        e = self._empty
        return grip_pos, e, e, gripper_state, e, e, e, grip_velp, gripper_vel

    def _step_callback(self) -> None:
        """The stock callback (fingers held closed, then ``mj_forward``), addresses precomputed."""
        if self.block_gripper:
            self.data.qpos[self._finger_qpos] = 0.0
            mujoco.mj_forward(self.model, self.data)

    # -- dynamics ----------------------------------------------------------------
    def _set_action(self, action: np.ndarray) -> None:
        if self.planar:
            action = action.copy()
            action[2] = 0.0
        super()._set_action(action)
        if self.planar:
            self.data.mocap_pos[0, 2] = self._mocap_z

    def _obstacle_force(self) -> float:
        """Largest normal force of a contact between a robot geom and the obstacle (0 if none)."""
        d = self.data
        if d.ncon == 0:
            return 0.0
        geom = d.contact.geom
        mine = geom == self._obstacle_geom
        if not mine.any():
            return 0.0
        fmax = 0.0
        for i in np.flatnonzero(mine.any(axis=1)):
            g1, g2 = geom[i]
            if self._robot_geom[g2 if g1 == self._obstacle_geom else g1]:
                mujoco.mj_contactForce(self.model, d, int(i), self._force)
                fmax = max(fmax, float(self._force[0]))
        return fmax

    def _mujoco_step(self, action: np.ndarray) -> None:
        if not self.has_obstacle:
            super()._mujoco_step(action)
            return
        m, d, k = self.model, self.data, self._obstacle_geom
        fmax = 0.0
        # The same physics as mj_step(nstep=n), but contacts are read after every
        # sub-step so that a brief touch within the 40 ms control step is not missed.
        # Cheap test first (~2 us): is the obstacle in any contact at all?
        for _ in range(self.n_substeps):
            mujoco.mj_step(m, d)
            if d.ncon and k in d.contact.geom.ravel().tolist():
                fmax = max(fmax, self._obstacle_force())
        self._step_force = fmax

    def reset(
        self, *, seed: int | None = None, options: dict | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        self._t = 0
        self._collided = False
        return super().reset(seed=seed, options=options)

    def step(
        self, action: np.ndarray
    ) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        if not self.has_obstacle:
            return super().step(action)
        if np.shape(action) != self.action_space.shape:
            raise ValueError("Action dimension mismatch")
        action = np.clip(action, self.action_space.low, self.action_space.high)
        self._set_action(action)
        self._mujoco_step(action)
        self._step_callback()
        if self.render_mode == "human":
            self.render()
        obs = self._get_obs()
        self._t += 1
        force = self._step_force
        collision = force > 0.0
        self._collided |= collision
        dist = float(np.linalg.norm(obs["achieved_goal"] - self.goal))
        success = dist <= self.delta
        info: dict[str, Any] = {
            "is_success": np.float32(success),
            "collision": bool(collision),
            "contact_force": force,
        }
        if self._t == self.horizon:
            info["is_safe_success"] = np.float32(success and not self._collided)
        reward = float(
            sparse_reward(
                obs["achieved_goal"], self.goal, collision, self.delta, self.alpha1, self.alpha2
            )
        )
        return obs, reward, False, False, info

    # -- goals and rewards ---------------------------------------------------------
    def _inside_obstacle(self, goal: np.ndarray) -> bool:
        if self.obstacle_box is None:
            return False
        lo, hi = self.obstacle_box
        return bool(np.all((goal > lo) & (goal < hi)))

    def _sample_goal(self) -> np.ndarray:
        """Reach's goal (on the plane for 2-D tasks), redrawn while inside the obstacle."""
        while True:
            goal = self.initial_gripper_xpos[:3] + self.np_random.uniform(
                -self.target_range, self.target_range, size=3
            )
            if self.plane_z is not None:
                goal[2] = self.plane_z
            if not self._inside_obstacle(goal):
                return goal.copy()

    def _is_success(self, achieved_goal: np.ndarray, desired_goal: np.ndarray) -> np.ndarray:
        d = np.linalg.norm(achieved_goal - desired_goal, axis=-1)
        if self.has_obstacle:
            return (d <= self.delta).astype(np.float32)
        return (d < self.distance_threshold).astype(np.float32)

    def compute_reward(self, achieved_goal: np.ndarray, goal: np.ndarray, info: Any) -> np.ndarray:
        """GoalEnv reward; for the obstacle task eq. 10 with the contact flag from ``info``.

        ``info`` is a step's info dict or a sequence of them (as HER libraries pass).
        """
        if not self.has_obstacle:
            return super().compute_reward(achieved_goal, goal, info)
        if isinstance(info, dict):
            collision = info["collision"]
        elif info is not None:
            collision = np.array([i["collision"] for i in np.ravel(info)], dtype=bool)
        else:
            raise ValueError("eq. 10 needs info['collision'] of each transition")
        return sparse_reward(achieved_goal, goal, collision, self.delta, self.alpha1, self.alpha2)


def _register() -> None:
    entry = f"{__name__}:FetchReachVariantEnv"
    specs: dict[str, tuple[dict[str, Any], int]] = {
        "ugarl/FetchReach2D-v0": ({"planar": True}, 50),
        "ugarl/FetchReachObstacle-v0": ({"obstacle_pos": DEFAULT_OBSTACLE_POS}, 100),
        "ugarl/FetchReachObstacle2D-v0": (
            {"planar": True, "obstacle_pos": DEFAULT_OBSTACLE_POS},
            100,
        ),
    }
    for env_id, (kwargs, horizon) in specs.items():
        if env_id not in gym.registry:
            gym.register(
                env_id,
                entry_point=entry,
                max_episode_steps=horizon,
                kwargs={**kwargs, "horizon": horizon},
            )


_register()
