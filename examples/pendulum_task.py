"""An example plugin task: gymnasium's Pendulum with actions in [-1, 1] and its reward as a
batched function of (obs, action, next_obs), so model-based algorithms can run on it too.

    HARNESS_PLUGINS=pendulum_task PYTHONPATH=examples harness run --algos trpo,slbo --envs pendulum ...
"""

from __future__ import annotations

import numpy as np
import torch
from gymnasium.envs.classic_control.pendulum import PendulumEnv

from harness.tasks import TaskSpec, register

MAX_TORQUE = 2.0


class UnitPendulum(PendulumEnv):
    """Pendulum-v1 with the action scaled to [-1, 1] (torque = 2·a, clipped by the env)."""

    def __init__(self, render_mode=None):
        super().__init__(render_mode=render_mode)
        self.action_space = type(self.action_space)(-1.0, 1.0, shape=(1,), dtype=np.float32)

    def step(self, action):
        return super().step(MAX_TORQUE * np.asarray(action, dtype=np.float32))


def reward(obs: torch.Tensor, action: torch.Tensor, next_obs: torch.Tensor) -> torch.Tensor:
    """Pendulum's -(θ² + 0.1 θ̇² + 0.001 u²) at the state before the step (θ from cos, sin)."""
    theta = torch.atan2(obs[..., 1], obs[..., 0])
    u = (MAX_TORQUE * action[..., 0]).clamp(-MAX_TORQUE, MAX_TORQUE)
    return -(theta**2 + 0.1 * obs[..., 2] ** 2 + 0.001 * u**2)


register(
    TaskSpec(
        name="pendulum",
        env_id="examples/UnitPendulum-v0",
        obs_dim=3,
        act_dim=1,
        horizon=200,
        reward_fn=reward,
        termination_fn=None,
        obs_layout={"cos_sin": (0, 2), "angular_velocity": (2, 3)},
        description="gymnasium's Pendulum, actions in [-1, 1] (example plugin)",
    ),
    f"{__name__}:UnitPendulum",
)
