"""Save and restore a running gymnasium env mid-episode, so a checkpointed run continues exactly:
the simulator's state, the episode's elapsed steps under the time limit, and the env's reset RNG.
Plain data only (tensors, ints, dicts). Supported: gymnasium MuJoCo envs (the integration state,
incl. warm-starts), dm_control suite envs through shimmy (physics state, step count, the task's
RNG), and envs of our own with `get_state` / `set_state`; any other env is refused with a clear
error rather than silently restarting its episode on resume."""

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


def _random_state(rs: np.random.RandomState) -> dict[str, Any]:
    """A legacy RandomState's state as plain data (checkpoints load with weights_only=True)."""
    name, keys, pos, has_gauss, cached = rs.get_state()
    return {
        "name": name,
        "keys": torch.from_numpy(keys.astype(np.int64)),
        "pos": int(pos),
        "has_gauss": int(has_gauss),
        "cached": float(cached),
    }


def _set_random_state(rs: np.random.RandomState, state: dict[str, Any]) -> None:
    rs.set_state((state["name"], state["keys"].numpy().astype(np.uint32), state["pos"], state["has_gauss"], state["cached"]))


def get_env_state(env: gym.Env) -> dict[str, Any]:
    inner = env.unwrapped
    rng = inner.np_random  # a Generator; shimmy's dm_control envs hold a legacy RandomState
    state: dict[str, Any] = {"rng": rng.bit_generator.state if hasattr(rng, "bit_generator") else _random_state(rng)}
    limit = _time_limit(env)
    if limit is not None:
        state["elapsed_steps"] = getattr(limit, "_elapsed_steps", None)
    if hasattr(inner, "model") and hasattr(inner, "data"):
        import mujoco

        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        buf = np.empty(mujoco.mj_stateSize(inner.model, spec))
        mujoco.mj_getState(inner.model, inner.data, buf, spec)
        state["physics"] = torch.from_numpy(buf)
    elif hasattr(inner, "_env") and hasattr(inner._env, "physics"):  # dm_control through shimmy
        dm = inner._env
        state["dm_control"] = {
            "physics": torch.from_numpy(dm.physics.get_state().copy()),
            "step_count": int(dm._step_count),
            "reset_next_step": bool(dm._reset_next_step),
            "task_rng": _random_state(dm.task.random),
        }
    elif hasattr(inner, "get_state") and hasattr(inner, "set_state"):  # envs of our own (the toy task)
        state["custom"] = inner.get_state()
    else:
        raise TypeError(
            f"cannot save the state of {type(inner).__name__} mid-episode (not a gymnasium MuJoCo "
            f"env, not dm_control, no get_state/set_state): give it get_state() and set_state(state)"
        )
    return state


def set_env_state(env: gym.Env, state: dict[str, Any]) -> None:
    # A fresh env's wrappers (OrderEnforcing, the passive checker) need one reset before a step;
    # everything that reset changed is overwritten from the saved state below.
    env.reset()
    inner = env.unwrapped
    rng = inner.np_random
    if hasattr(rng, "bit_generator"):
        rng.bit_generator.state = state["rng"]
    else:
        _set_random_state(rng, state["rng"])
    limit = _time_limit(env)
    if limit is not None and "elapsed_steps" in state:
        limit._elapsed_steps = state["elapsed_steps"]
    if "physics" in state:
        import mujoco

        mujoco.mj_setState(inner.model, inner.data, state["physics"].numpy(), mujoco.mjtState.mjSTATE_INTEGRATION)
        mujoco.mj_forward(inner.model, inner.data)
        mujoco.mj_subtreeVel(inner.model, inner.data)
    elif "dm_control" in state:
        dm, saved = inner._env, state["dm_control"]
        with dm.physics.reset_context():
            dm.physics.set_state(saved["physics"].numpy())
        dm._step_count, dm._reset_next_step = saved["step_count"], saved["reset_next_step"]
        _set_random_state(dm.task.random, saved["task_rng"])
    elif "custom" in state:
        inner.set_state(state["custom"])
