"""The task registry: short CLI names -> tasks with their env factory, batched reward and
termination functions of (obs, action, next_obs), and the observation layout."""

from __future__ import annotations

import dataclasses
from typing import Callable

import gymnasium as gym

from algos.base import RewardFn, TerminationFn
from harness.tasks import toy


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

    def make_env(self) -> gym.Env:
        return gym.make(self.env_id, max_episode_steps=self.horizon)


_TASKS: dict[str, TaskSpec] = {}
# The paper's five tasks (Figure 1), the default grid of `harness run`.
PAPER_TASKS = ["swimmer", "halfcheetah", "ant", "walker2d", "humanoid"]


def _register(spec: TaskSpec, entry_point: str | Callable) -> None:
    if spec.env_id not in gym.registry:
        gym.register(spec.env_id, entry_point=entry_point, max_episode_steps=spec.horizon)
    _TASKS[spec.name] = spec


_register(
    TaskSpec(
        name="point", env_id="slbo/Point-v0", obs_dim=2, act_dim=2, horizon=toy.HORIZON,
        reward_fn=toy.reward, termination_fn=toy.termination,
        obs_layout={"position": (0, 2)}, description="toy 2-D point mass driven to the origin",
    ),
    "harness.tasks.toy:PointEnv",
)


def names() -> list[str]:
    return list(_TASKS)


def get_task(name: str) -> TaskSpec:
    if name not in _TASKS:
        raise KeyError(f"unknown task {name!r}; valid: {', '.join(names())}")
    return _TASKS[name]
