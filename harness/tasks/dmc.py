"""dm_control suite tasks through shimmy, flattened observations, horizon 500.

They have no reward function of observations (the suite's rewards read simulator internals), so
the registry marks them and model-based algorithms refuse them.
"""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np


def make_dmc(domain_task: str, render_mode: str | None = None) -> gym.Env:
    with warnings.catch_warnings():
        # dm_control, when first imported, probes the OpenGL platforms from GLFW on (MUJOCO_GL picks
        # one instead); without a display GLFW warns, though a task that is not rendered needs none.
        warnings.filterwarnings("ignore", module="glfw")
        import shimmy  # noqa: F401  (registers dm_control/<domain>-<task>-v0, imports dm_control)

        env = gym.make(f"dm_control/{domain_task}-v0", render_mode=render_mode).unwrapped
    env = gym.wrappers.FlattenObservation(env)
    env = gym.wrappers.TransformObservation(
        env, lambda o: o.astype(np.float64), gym.spaces.Box(-np.inf, np.inf, env.observation_space.shape, np.float64)
    )
    low, high = env.action_space.low, env.action_space.high
    if not (np.all(low == -1.0) and np.all(high == 1.0)):
        env = gym.wrappers.RescaleAction(env, -1.0, 1.0)
    return env


# domain-task -> (obs_dim, act_dim); checked against the environments by the tests.
DMC_TASKS = {
    "cheetah-run": (17, 6),
    "walker-walk": (24, 6),
    "hopper-hop": (15, 4),
    "humanoid-walk": (67, 21),
}
