"""Batched reward and termination functions of (obs, action, next_obs) for the rllab-style tasks.

Model-based algorithms compute rewards and dones of imagined transitions with these. They read
the observation layout (`layout`), the same quantities that `harness.tasks.rllab` reads from the
simulator; tests check that both agree on random transitions of every task. Shapes: obs and
next_obs (B, obs_dim), action (B, act_dim) normalised -> (B,).
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import torch

# (nq, nv) of the models (Humanoid: rllab's simple humanoid); the observation is qpos, qvel, [rotation 9], COM pos 3, COM vel 3.
SIZES = {
    "swimmer": (5, 5),
    "halfcheetah": (9, 9),
    "hopper": (6, 6),
    "walker2d": (9, 9),
    "ant": (15, 14),
    "humanoid": (17, 16),
}


def layout(task: str) -> dict[str, tuple[int, int]]:
    nq, nv = SIZES[task]
    parts = {"qpos": (0, nq), "qvel": (nq, nq + nv)}
    end = nq + nv
    if task == "ant":
        parts["torso_rotation"] = (end, end + 9)
        end += 9
    parts["com_position"] = (end, end + 3)
    parts["com_velocity"] = (end + 3, end + 6)
    return parts


@dataclasses.dataclass(frozen=True)
class LocomotionReward:
    """v_x + alive − ctrl_cost·Σ a² − lateral_cost·(v_y² + v_z²), v = COM velocity in next_obs."""

    alive: float
    ctrl_cost: float
    clip_action: bool = False  # HalfCheetah's control cost uses clip(a, −1, 1)
    lateral_cost: float = 0.0

    def __call__(self, obs: torch.Tensor, action: torch.Tensor, next_obs: torch.Tensor) -> torch.Tensor:
        v = next_obs[..., -3:]
        a = action.clamp(-1.0, 1.0) if self.clip_action else action
        reward = v[..., 0] + self.alive - self.ctrl_cost * (a * a).sum(-1)
        if self.lateral_cost:
            reward = reward - self.lateral_cost * (v[..., 1] ** 2 + v[..., 2] ** 2)
        return reward


REWARDS: dict[str, LocomotionReward] = {
    "swimmer": LocomotionReward(alive=0.0, ctrl_cost=0.005),
    "halfcheetah": LocomotionReward(alive=0.0, ctrl_cost=0.05, clip_action=True),
    "hopper": LocomotionReward(alive=1.0, ctrl_cost=0.005),
    "walker2d": LocomotionReward(alive=1.0, ctrl_cost=0.001),
    "ant": LocomotionReward(alive=0.05, ctrl_cost=0.005),
    "humanoid": LocomotionReward(alive=0.2, ctrl_cost=5e-4, lateral_cost=5e-3),
}


# Healthy-state tests as open boxes lower < x < upper over a slice of the observation: one
# comparison pair for all conditions (imagined rollouts call these 400,000 times per SLBO stage at
# batch 8, where each extra kernel costs as much as the arithmetic). A bound of ±inf makes the
# test "finite"; NaN fails every comparison, so it is never healthy.
_INF = float("inf")


class _Box:
    """Bounds lower < x < upper, kept in float64 and rounded to x's dtype (as the scalars would
    be) once per dtype and device, not on every call."""

    def __init__(self, lower: list[float], upper: list[float]) -> None:
        self.lower, self.upper = torch.tensor(lower, dtype=torch.float64), torch.tensor(upper, dtype=torch.float64)
        self._rounded: dict[tuple[torch.dtype, torch.device], tuple[torch.Tensor, torch.Tensor]] = {}

    def bounds(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        key = (x.dtype, x.device)
        if key not in self._rounded:
            self._rounded[key] = (self.lower.to(x), self.upper.to(x))
        return self._rounded[key]


def _outside(x: torch.Tensor, box: _Box) -> torch.Tensor:
    lower, upper = box.bounds(x)
    return ~((x > lower) & (x < upper)).all(-1)


# hopper: all of qpos, qvel finite, |qpos[3:], qvel| < 100, height > 0.7, |pitch| < 0.2
_HOPPER = _Box([-_INF, 0.7, -0.2] + [-100.0] * 9, [_INF, _INF, 0.2] + [100.0] * 9)
# walker2d: 0.8 < height < 2, -1 < pitch < 1
_WALKER2D = _Box([0.8, -1.0], [2.0, 1.0])


def hopper_done(obs, action, next_obs):
    nq, nv = SIZES["hopper"]
    return _outside(next_obs[..., : nq + nv], _HOPPER)


def walker2d_done(obs, action, next_obs):
    return _outside(next_obs[..., 1:3], _WALKER2D)


def ant_done(obs, action, next_obs):
    z = next_obs[..., 2]
    # |x| < inf: finite (NaN compares false)
    return ~((next_obs.abs() < _INF).all(-1) & (z >= 0.2) & (z <= 1.0))


def humanoid_done(obs, action, next_obs):
    z = next_obs[..., 2]
    return (z < 0.8) | (z > 2.0)


# None: the task never terminates early (its episodes end only at the horizon).
TERMINATIONS: dict[str, Callable | None] = {
    "swimmer": None,
    "halfcheetah": None,
    "hopper": hopper_done,
    "walker2d": walker2d_done,
    "ant": ant_done,
    "humanoid": humanoid_done,
}
