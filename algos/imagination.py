"""Imagined rollouts: the policy and the learned model stepped together, batched.

`n_rollouts` rollouts of `horizon` steps start from real reset states; rewards and dones come from
the task's batched functions of (obs, action, next_obs); a rollout that terminates restarts from a
fresh real reset state. The result is a `TransitionBatch` of n_rollouts × horizon samples laid
out rollout by rollout, each rollout's last step a time-out, for the same TRPO update as real data.
"""

from __future__ import annotations

import numpy as np
import torch

from algos.base import RewardFn, TerminationFn
from algos.common.policy import NumpyActor
from algos.common.trpo_step import TransitionBatch
from algos.dynamics import NumpyDynamics


def imagine(actor: NumpyActor, model: NumpyDynamics, reset_states: np.ndarray, reward_fn: RewardFn,
            termination_fn: TerminationFn, n_rollouts: int, horizon: int, rng: np.random.Generator) -> TransitionBatch:
    obs_dim, act_dim = reset_states.shape[1], actor.std.shape[0]
    obs = np.empty((horizon, n_rollouts, obs_dim), np.float32)
    actions = np.empty((horizon, n_rollouts, act_dim), np.float32)
    next_obs = np.empty((horizon, n_rollouts, obs_dim), np.float32)
    terminals = np.empty((horizon, n_rollouts), bool)
    s = reset_states[rng.integers(len(reset_states), size=n_rollouts)]
    for t in range(horizon):
        a = actor.sample(s, rng)
        s_next = model(s, a)
        obs[t], actions[t], next_obs[t] = s, a, s_next
        done = termination_fn(torch.from_numpy(s), torch.from_numpy(a), torch.from_numpy(s_next)).numpy()
        # A model that diverges ends its rollout rather than feeding inf/NaN to TRPO.
        diverged = ~np.isfinite(s_next).all(-1)
        if diverged.any():
            next_obs[t][diverged] = s[diverged]
            done = done | diverged
        terminals[t] = done
        if done.any():
            s_next = s_next.copy()
            s_next[done] = reset_states[rng.integers(len(reset_states), size=int(done.sum()))]
        s = s_next
    # Rollout-major order: each rollout's steps are consecutive, as TRPO's GAE expects.
    obs, actions, next_obs = (x.transpose(1, 0, 2).reshape(-1, x.shape[-1]) for x in (obs, actions, next_obs))
    terminals = terminals.T.reshape(-1)
    timeouts = np.zeros_like(terminals)
    timeouts[horizon - 1 :: horizon] = True
    timeouts &= ~terminals
    obs_t, act_t, next_t = torch.from_numpy(obs), torch.from_numpy(actions), torch.from_numpy(next_obs)
    with torch.no_grad():
        # The real env receives clipped actions (as in collection), so the rewards see them too.
        rewards = reward_fn(obs_t, act_t.clamp(-1.0, 1.0), next_t).float()
    return TransitionBatch(obs_t, act_t, rewards, next_t, torch.from_numpy(terminals), torch.from_numpy(timeouts))
