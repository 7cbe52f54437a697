"""The paper's rllab-style MuJoCo tasks, rebuilt on gymnasium's bundled models.

Each task loads gymnasium's XML from the installed package and sets rllab's timestep, integrator,
frame skip and every other model parameter in which the two files differ (solver iterations and
flags, joint armature, contact solimp, each actuator's torque limit written as rllab writes it:
ctrlrange ±limit, gear 1) at load time through `mujoco.MjSpec`, so no model file is copied. Observations are
rllab's: concat(qpos incl. root position, qvel, [Ant: torso rotation matrix], torso-subtree COM
position, COM velocity), with no contact forces. Actions are normalised to [-1, 1] and mapped
affinely onto the actuator control range (MuJoCo clamps to ctrlrange). Rewards and terminations
are computed here from the simulator's state; `harness.tasks.rewards` computes the same from
observations, batched, for imagined transitions (the tests check they agree).

Differences from rllab that remain are listed in `TaskPhysics.differences` and in the README.
"""

from __future__ import annotations

import dataclasses
import os
import warnings
from typing import Callable

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium.envs.mujoco.mujoco_env import MujocoEnv
from gymnasium.utils import EzPickle

from harness.tasks import simple_humanoid

ASSETS = os.path.join(os.path.dirname(gym.__file__), "envs", "mujoco", "assets")


@dataclasses.dataclass(frozen=True)
class TaskPhysics:
    xml: str  # file in gymnasium's assets folder
    timestep: float
    integrator: str  # "euler" | "rk4"
    frame_skip: int
    init_qpos: tuple[float, ...] | None = None  # None keeps the model's initial qpos
    with_rotation: bool = False  # Ant appends the torso rotation matrix
    # rllab's torque limit per actuated joint: ctrlrange ±limit with gear 1 (None: the model's own)
    torques: dict[str, float] | None = None
    iterations: int | None = None  # solver iterations (None: the model's, MuJoCo's default 100)
    warmstart: bool = True  # rllab's Swimmer has <flag warmstart="disable"/>
    armature: float | None = None  # every joint's armature (None: the model's own)
    solimp: tuple[float, ...] | None = None  # every geom's solimp (None: the model's own)
    # edits the model's structure first (Humanoid: gymnasium's full humanoid into rllab's simple one)
    edit: Callable[[mujoco.MjSpec], None] | None = None
    differences: str = ""

    @property
    def control_dt(self) -> float:
        return self.timestep * self.frame_skip


# rllab's simulation settings (rllab commit b3a2899), applied to gymnasium's models.
# Compared attribute by attribute with rllab's vendor/mujoco_models files (options, flags, joint and
# geom defaults, per-joint and per-geom overrides, actuators); what is set here is every difference
# found except those listed in `differences`.
PHYSICS: dict[str, TaskPhysics] = {
    "swimmer": TaskPhysics(
        "swimmer.xml",
        0.001,
        "euler",
        50,
        torques={"motor1_rot": 50.0, "motor2_rot": 50.0},
        iterations=1000,
        warmstart=False,
        armature=0.0,  # gymnasium: torque 150, armature 0.1
    ),
    "halfcheetah": TaskPhysics("half_cheetah.xml", 0.01, "euler", 1),  # the files are identical
    "hopper": TaskPhysics(
        "hopper.xml",
        0.02,
        "rk4",
        1,
        torques={"thigh_joint": 200.0, "leg_joint": 200.0, "foot_joint": 200.0},
        differences="root joints ordered rootx, rootz, rooty (rllab: rootz, rootx, rooty): qpos[0:3] permuted",
    ),
    "walker2d": TaskPhysics(
        "walker2d.xml",
        0.005,
        "euler",
        1,
        torques={
            "thigh_joint": 150.0,
            "leg_joint": 100.0,
            "foot_joint": 100.0,  # gymnasium: thighs 100
            "thigh_left_joint": 150.0,
            "leg_left_joint": 100.0,
            "foot_left_joint": 100.0,
        },
        differences="root joints ordered rootx, rootz, rooty (rllab: rootz, rootx, rooty): qpos[0:3] permuted",
    ),
    "ant": TaskPhysics(
        "ant.xml",
        0.02,
        "rk4",
        1,
        # rllab's ant starts lower (torso z = 0.55) with the legs bent.
        init_qpos=(0.0, 0.0, 0.55, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, -1.0, 0.0, -1.0, 0.0, 1.0),
        with_rotation=True,
        torques={f"{part}_{leg}": 150.0 for leg in (1, 2, 3, 4) for part in ("hip", "ankle")},
        solimp=(0.8, 0.8, 0.01, 0.5, 2.0),  # rllab's default geom solimp ".8 .8 .01" (gymnasium: MuJoCo's)
    ),
    "humanoid": TaskPhysics(
        "humanoid.xml",
        0.01,
        "rk4",
        1,
        edit=simple_humanoid.to_simple_humanoid,
        torques=simple_humanoid.TORQUES,  # hips and knees 100, shoulders 20 (gymnasium: ±0.4 × gear 25-300)
        differences="rllab's simple humanoid rebuilt from gymnasium's full one (harness/tasks/simple_humanoid.py); "
        "joints keep gymnasium's names (hip_x, hip_y for rllab's hip1, hip3)",
    ),
}

_INTEGRATORS = {"euler": mujoco.mjtIntegrator.mjINT_EULER, "rk4": mujoco.mjtIntegrator.mjINT_RK4}


def apply_rllab_physics(spec: mujoco.MjSpec, physics: TaskPhysics) -> None:
    """Set rllab's simulation settings and model parameters on gymnasium's model before compiling."""
    if physics.edit is not None:
        physics.edit(spec)
    spec.option.timestep = physics.timestep
    spec.option.integrator = _INTEGRATORS[physics.integrator]
    if physics.iterations is not None:
        spec.option.iterations = physics.iterations
    if not physics.warmstart:
        spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_WARMSTART
    if physics.armature is not None:
        for joint in spec.joints:
            joint.armature = physics.armature
    if physics.solimp is not None:
        for geom in spec.geoms:
            geom.solimp = list(physics.solimp)
    if physics.torques is not None:
        targets = {actuator.target: actuator for actuator in spec.actuators}
        if set(targets) != set(physics.torques):
            raise ValueError(f"{physics.xml}: actuated joints {sorted(targets)} are not {sorted(physics.torques)}")
        for joint, limit in physics.torques.items():
            targets[joint].ctrlrange = [-limit, limit]
            targets[joint].gear = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0]


class RllabEnv(MujocoEnv, EzPickle):
    """One rllab-style task. Subclasses set `task` (a key of PHYSICS) and define `_reward_done`."""

    metadata = {"render_modes": ["human", "rgb_array", "depth_array"]}
    task: str = ""

    def __init__(self, render_mode: str | None = None, **kwargs) -> None:
        EzPickle.__init__(self, render_mode=render_mode, **kwargs)
        self.physics = PHYSICS[self.task]
        MujocoEnv.__init__(
            self,
            os.path.join(ASSETS, self.physics.xml),
            self.physics.frame_skip,
            observation_space=None,
            render_mode=render_mode,
            **kwargs,
        )
        self.metadata = {**self.metadata, "render_fps": int(round(1.0 / self.dt))}
        if self.physics.init_qpos is not None:
            self.init_qpos = np.array(self.physics.init_qpos, dtype=np.float64)
        self._torso = self.model.body("torso").id
        self._ctrl_lo, self._ctrl_hi = self.model.actuator_ctrlrange.T.copy()
        obs_dim = self._get_obs().shape[0]
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, shape=(obs_dim,), dtype=np.float64)

    def _initialize_simulation(self):
        spec = mujoco.MjSpec.from_file(self.fullpath)
        apply_rllab_physics(spec, PHYSICS[self.task])
        with warnings.catch_warnings():  # half_cheetah.xml's deprecated 'settotalmass'; same model
            warnings.simplefilter("ignore")
            model = spec.compile()
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, self.height)
        return model, mujoco.MjData(model)

    def _set_action_space(self):
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(self.model.nu,), dtype=np.float32)
        return self.action_space

    def _get_obs(self) -> np.ndarray:
        parts = [self.data.qpos.flat, self.data.qvel.flat]
        if self.physics.with_rotation:
            parts.append(self.data.xmat[self._torso].flat)
        parts += [self.data.subtree_com[self._torso], self.data.subtree_linvel[self._torso]]
        return np.concatenate(parts)

    def _sync(self) -> None:
        # subtree_com needs mj_forward on the new state; subtree_linvel is only filled by
        # mj_subtreeVel (after mj_step / mj_forward alone it reads zero).
        mujoco.mj_forward(self.model, self.data)
        mujoco.mj_subtreeVel(self.model, self.data)

    def reset_model(self) -> np.ndarray:
        qpos = self.init_qpos + 0.01 * self.np_random.standard_normal(self.model.nq)
        qvel = self.init_qvel + 0.1 * self.np_random.standard_normal(self.model.nv)
        self.set_state(qpos, qvel)
        self._sync()
        return self._get_obs()

    def step(self, action):
        action = np.asarray(action, dtype=np.float64)
        self.data.ctrl[:] = self._ctrl_lo + (action + 1.0) * 0.5 * (self._ctrl_hi - self._ctrl_lo)
        mujoco.mj_step(self.model, self.data, nstep=self.frame_skip)
        self._sync()
        obs = self._get_obs()
        reward, terminated = self._reward_done(action)
        if self.render_mode == "human":
            self.render()
        return obs, reward, terminated, False, {}

    # COM velocity of the whole robot (the torso's subtree), read from the simulator.
    def _com_velocity(self) -> np.ndarray:
        return self.data.subtree_linvel[self._torso]

    def _reward_done(self, a: np.ndarray) -> tuple[float, bool]:
        raise NotImplementedError


class SwimmerEnv(RllabEnv):
    task = "swimmer"

    def _reward_done(self, a):
        return float(self._com_velocity()[0] - 0.005 * np.sum(a**2)), False


class HalfCheetahEnv(RllabEnv):
    task = "halfcheetah"

    def _reward_done(self, a):
        return float(self._com_velocity()[0] - 0.05 * np.sum(np.clip(a, -1.0, 1.0) ** 2)), False


class HopperEnv(RllabEnv):
    task = "hopper"

    def _reward_done(self, a):
        reward = self._com_velocity()[0] + 1.0 - 0.005 * np.sum(a**2)
        state = np.concatenate([self.data.qpos, self.data.qvel])
        height, pitch = self.data.qpos[1], self.data.qpos[2]
        healthy = np.isfinite(state).all() and (np.abs(state[3:]) < 100).all() and height > 0.7 and abs(pitch) < 0.2
        return float(reward), not healthy


class Walker2dEnv(RllabEnv):
    task = "walker2d"

    def _reward_done(self, a):
        reward = self._com_velocity()[0] + 1.0 - 0.001 * np.sum(a**2)
        height, pitch = self.data.qpos[1], self.data.qpos[2]
        healthy = 0.8 < height < 2.0 and -1.0 < pitch < 1.0
        return float(reward), not healthy


class AntEnv(RllabEnv):
    task = "ant"

    def _reward_done(self, a):
        reward = self._com_velocity()[0] + 0.05 - 0.005 * np.sum(a**2)
        z = self.data.qpos[2]
        state = self._get_obs()
        healthy = np.isfinite(state).all() and 0.2 <= z <= 1.0
        return float(reward), not healthy


class HumanoidEnv(RllabEnv):
    task = "humanoid"

    def _reward_done(self, a):
        v = self._com_velocity()
        reward = v[0] + 0.2 - 5e-4 * np.sum(a**2) - 5e-3 * (v[1] ** 2 + v[2] ** 2)
        z = self.data.qpos[2]
        return float(reward), bool(z < 0.8 or z > 2.0)


ENVS: dict[str, type[RllabEnv]] = {
    cls.task: cls for cls in (SwimmerEnv, HalfCheetahEnv, HopperEnv, Walker2dEnv, AntEnv, HumanoidEnv)
}
