"""Save and restore a running gymnasium MuJoCo env mid-episode, so a checkpointed run continues
exactly: the simulator's integration state (incl. warm-starts), the episode's elapsed steps under
the time limit, and the env's reset RNG. Plain data only (tensors, ints, dicts)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch


def _time_limit(env: gym.Env) -> gym.wrappers.TimeLimit | None:
    while isinstance(env, gym.Wrapper):
        if isinstance(env, gym.wrappers.TimeLimit):
            return env
        env = env.env
    return None


def get_env_state(env: gym.Env) -> dict[str, Any]:
    inner = env.unwrapped
    state: dict[str, Any] = {"rng": inner.np_random.bit_generator.state}
    limit = _time_limit(env)
    if limit is not None:
        state["elapsed_steps"] = getattr(limit, "_elapsed_steps", None)
    if hasattr(inner, "model") and hasattr(inner, "data"):
        import mujoco

        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        buf = np.empty(mujoco.mj_stateSize(inner.model, spec))
        mujoco.mj_getState(inner.model, inner.data, buf, spec)
        state["physics"] = torch.from_numpy(buf)
    elif hasattr(inner, "get_state"):  # envs of our own (the toy task)
        state["custom"] = inner.get_state()
    return state


def set_env_state(env: gym.Env, state: dict[str, Any]) -> None:
    # A fresh env's wrappers (OrderEnforcing, the passive checker) need one reset before a step;
    # everything that reset changed is overwritten from the saved state below.
    env.reset()
    inner = env.unwrapped
    inner.np_random.bit_generator.state = state["rng"]
    limit = _time_limit(env)
    if limit is not None and "elapsed_steps" in state:
        limit._elapsed_steps = state["elapsed_steps"]
    if "physics" in state:
        import mujoco

        mujoco.mj_setState(inner.model, inner.data, state["physics"].numpy(), mujoco.mjtState.mjSTATE_INTEGRATION)
        mujoco.mj_forward(inner.model, inner.data)
        mujoco.mj_subtreeVel(inner.model, inner.data)
    elif "custom" in state:
        inner.set_state(state["custom"])
