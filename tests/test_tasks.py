"""The task suite: gymnasium conformance, batched rewards/dones vs env.step, determinism, time-outs."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

from harness.tasks import get_task, names
from harness.tasks.dmc import DMC_TASKS

# Built from the registry, so a task registered by a plugin (harness.tasks.register) is checked too.
RLLAB = ["swimmer", "halfcheetah", "hopper", "walker2d", "ant", "humanoid"]
WITH_REWARD_FN = [n for n in names() if get_task(n).reward_fn is not None]


@pytest.mark.parametrize("name", names())
def test_check_env(name):
    """Gymnasium's checker on the env the harness steps (for a dm_control task: our flattening and
    rescaling wrappers, not the bare third-party env); its warnings are errors (pyproject's
    filterwarnings). Planted bugs that fail it: float32 observations under a float64 space; an
    observation one entry short; a reset that ignores its seed."""
    env = get_task(name).make_env()
    with warnings.catch_warnings():
        # the one advice that is no broken contract: we check the wrapped env on purpose
        warnings.filterwarnings("ignore", message=".*is different from the unwrapped version", category=UserWarning)
        check_env(env, skip_render_check=True, skip_close_check=True)


@pytest.mark.parametrize("name", names())
def test_spaces_match_registry(name):
    task = get_task(name)
    env = task.make_env()
    obs, _ = env.reset(seed=0)
    assert obs.shape == (task.obs_dim,)
    assert env.action_space.shape == (task.act_dim,)
    assert np.all(env.action_space.low == -1) and np.all(env.action_space.high == 1)
    assert task.has_reward_fn == (name not in DMC_TASKS)


def _random_transitions(name: str, n: int, seed: int = 0):
    env = get_task(name).make_env()
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    rows = []
    while len(rows) < n:
        # Beyond [-1, 1] too: control costs use the unclipped action (HalfCheetah's clips).
        action = rng.uniform(-1.3, 1.3, size=env.action_space.shape)
        next_obs, reward, terminated, truncated, _ = env.step(action)
        rows.append((obs, action, next_obs, reward, terminated))
        obs = next_obs
        if terminated or truncated:
            obs, _ = env.reset()
    obs, act, nxt, rew, term = (np.array(x) for x in zip(*rows))
    return (torch.as_tensor(obs), torch.as_tensor(act), torch.as_tensor(nxt)), rew, term


@pytest.mark.parametrize("name", WITH_REWARD_FN)
@pytest.mark.heavy
def test_batched_reward_and_termination_match_env_step(name):
    task = get_task(name)
    batch, reward, terminated = _random_transitions(name, 2000)
    np.testing.assert_allclose(task.reward_fn(*batch).numpy(), reward, atol=1e-4, rtol=0)
    if task.termination_fn is None:  # a task that never terminates early
        assert not terminated.any()
    else:
        np.testing.assert_array_equal(task.termination_fn(*batch).numpy(), terminated)


@pytest.mark.parametrize("name", ["hopper", "ant"])
def test_non_finite_states_terminate(name):
    task = get_task(name)
    env = task.make_env()
    obs = torch.as_tensor(env.reset(seed=0)[0]).repeat(3, 1)
    healthy = obs.clone()
    obs[0, 3], obs[1, 4] = float("nan"), float("inf")
    action = torch.zeros(3, task.act_dim)
    np.testing.assert_array_equal(task.termination_fn(healthy, action, healthy).numpy(), [False] * 3)
    np.testing.assert_array_equal(task.termination_fn(obs, action, obs).numpy(), [True, True, False])


@pytest.mark.parametrize("name", ["hopper", "walker2d", "humanoid"])  # ant rarely falls at random
def test_random_play_reaches_terminal_states(name):
    # The agreement test above is only meaningful for dones if some transitions terminate.
    _, _, terminated = _random_transitions(name, 2000)
    assert terminated.sum() > 0


@pytest.mark.parametrize("name", names())
def test_same_seed_same_actions_same_trajectory(name):
    def rollout():
        env = get_task(name).make_env()
        obs, _ = env.reset(seed=123)
        actions = np.random.default_rng(7).uniform(-1, 1, size=(50, env.action_space.shape[0]))
        return np.array([obs] + [env.step(a)[0] for a in actions])

    np.testing.assert_array_equal(rollout(), rollout())


def test_horizon_cut_is_truncation_not_termination():
    env = get_task("halfcheetah").make_env()
    env.reset(seed=0)
    for t in range(1, 501):
        _, _, terminated, truncated, _ = env.step(np.zeros(6))
        assert not terminated
        assert truncated == (t == 500)


@pytest.mark.parametrize("name", RLLAB)
def test_com_velocity_is_nonzero_while_moving(name):
    task = get_task(name)
    start, stop = task.obs_layout["com_velocity"]
    env = task.make_env()
    env.reset(seed=0)
    velocities = [env.step(np.ones(task.act_dim) * 0.8)[0][start:stop] for _ in range(5)]
    assert np.abs(np.array(velocities)).max() > 1e-3


@pytest.mark.parametrize("name", names())
def test_layout_covers_observation(name):
    task = get_task(name)
    spans = sorted(task.obs_layout.values())
    assert spans[0][0] == 0 and spans[-1][1] == task.obs_dim
    assert all(a[1] == b[0] for a, b in zip(spans, spans[1:]))


def test_unknown_task_lists_valid_names():
    with pytest.raises(KeyError, match="valid: .*halfcheetah"):
        get_task("cheetah")
