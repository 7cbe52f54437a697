"""The task registry: short CLI names -> tasks with their env factory, batched reward and
termination functions of (obs, action, next_obs), and the observation layout."""

from __future__ import annotations

import dataclasses
import functools
from typing import Callable

import gymnasium as gym

from algos.base import RewardFn, TerminationFn
from harness.tasks import rewards, toy
from harness.tasks.dmc import DMC_TASKS, make_dmc
from harness.tasks.rllab import ENVS, PHYSICS


@dataclasses.dataclass(frozen=True)
class TaskSpec:
    name: str  # short CLI name
    env_id: str  # registered gymnasium id
    obs_dim: int
    act_dim: int
    horizon: int
    reward_fn: RewardFn | None
    termination_fn: TerminationFn | None
    obs_layout: dict[str, tuple[int, int]]  # what each slice [start, stop) of the observation is
    description: str = ""
    control_dt: float | None = None
    differences: str = ""  # from rllab, for the README's task table
    # Raised when the task's physics, observation, reward or termination change, so that finished
    # runs of this task (and only of it) stop counting as results of the current task. From 2 on
    # it is part of the runs' result hash; 1 leaves every earlier hash as it was.
    version: int = 1

    @property
    def has_reward_fn(self) -> bool:
        return self.reward_fn is not None

    def make_env(self) -> gym.Env:
        return gym.make(self.env_id, max_episode_steps=self.horizon)


_TASKS: dict[str, TaskSpec] = {}
# The paper's five tasks (Figure 1), the default grid of `harness run`.
PAPER_TASKS = ["swimmer", "halfcheetah", "ant", "walker2d", "humanoid"]


def register(spec: TaskSpec, entry_point: str | Callable) -> None:
    """Add a task: its `TaskSpec` and the gymnasium entry point of its env (a "module:Class"
    string, or a callable returning the env). A plugin module named in $HARNESS_PLUGINS may call
    this (worker processes import the same plugins, so the task runs on the process pool too).
    `reward_fn` / `termination_fn` of (obs, action, next_obs), batched, are what model-based
    algorithms need; `tests/test_tasks.py` checks every registered task, including yours."""
    if spec.name in _TASKS and _TASKS[spec.name] != spec:
        raise ValueError(f"task {spec.name!r} is already registered with another spec")
    if spec.env_id not in gym.registry:
        gym.register(spec.env_id, entry_point=entry_point, max_episode_steps=spec.horizon)
    _TASKS[spec.name] = spec


register(
    TaskSpec(
        name="point",
        env_id="slbo/Point-v0",
        obs_dim=2,
        act_dim=2,
        horizon=toy.HORIZON,
        reward_fn=toy.reward,
        termination_fn=toy.termination,
        obs_layout={"position": (0, 2)},
        description="toy 2-D point mass driven to the origin",
    ),
    "harness.tasks.toy:PointEnv",
)


_ENV_IDS = {
    "swimmer": "Swimmer",
    "halfcheetah": "HalfCheetah",
    "hopper": "Hopper",
    "walker2d": "Walker2d",
    "ant": "Ant",
    "humanoid": "Humanoid",
}
# TaskSpec.version of the tasks whose physics changed after their first results.
_VERSIONS = {"humanoid": 2}  # 2: rllab's simple humanoid (1 was gymnasium's full humanoid)
for _name, _cls in ENVS.items():
    _layout = rewards.layout(_name)
    _obs_dim = _layout["com_velocity"][1]
    _nq, _nv = rewards.SIZES[_name]
    register(
        TaskSpec(
            name=_name,
            env_id=f"slbo/{_ENV_IDS[_name]}-v0",
            obs_dim=_obs_dim,
            act_dim={"swimmer": 2, "halfcheetah": 6, "hopper": 3, "walker2d": 6, "ant": 8, "humanoid": 10}[_name],
            horizon=500,
            reward_fn=rewards.REWARDS[_name],
            termination_fn=rewards.TERMINATIONS[_name],
            obs_layout=_layout,
            description=f"rllab-style {_ENV_IDS[_name]}",
            control_dt=PHYSICS[_name].control_dt,
            differences=PHYSICS[_name].differences,
            version=_VERSIONS.get(_name, 1),
        ),
        f"{_cls.__module__}:{_cls.__name__}",
    )

for _name, (_obs_dim, _act_dim) in DMC_TASKS.items():
    register(
        TaskSpec(
            name=_name,
            env_id=f"slbo/dmc-{_name}-v0",
            obs_dim=_obs_dim,
            act_dim=_act_dim,
            horizon=500,
            reward_fn=None,
            termination_fn=None,
            obs_layout={"flattened": (0, _obs_dim)},
            description=f"dm_control suite {_name} (no reward function of observations)",
        ),
        functools.partial(make_dmc, _name),
    )


def names() -> list[str]:
    return list(_TASKS)


def get_task(name: str) -> TaskSpec:
    if name not in _TASKS:
        raise KeyError(f"unknown task {name!r}; valid: {', '.join(names())}")
    return _TASKS[name]


# Plugin modules ($HARNESS_PLUGINS) may register tasks: load them before any task is looked up.
from harness.record import plugins  # noqa: E402

plugins.load()
