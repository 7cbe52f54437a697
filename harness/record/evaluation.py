"""The harness's evaluation, the same for every algorithm: episodes of the task from start states
fixed by the run's seed, with sampled actions (the paper's protocol) or the mean action."""

from __future__ import annotations

import numpy as np

# Evaluation episodes start from the same states at every evaluation of every algorithm with
# this seed, so curves differ by the policy, not by the luck of the start states.
EVAL_SEED_OFFSET = 1_000_003


def evaluate(algo, task, seed: int, episodes: int, deterministic: bool) -> np.ndarray:
    """Returns of `episodes` episodes, stepped together so the policy acts on a batch."""
    envs = [task.make_env() for _ in range(episodes)]
    obs = np.stack([env.reset(seed=seed * EVAL_SEED_OFFSET % 2**31 + i)[0] for i, env in enumerate(envs)])
    returns = np.zeros(episodes)
    alive = np.ones(episodes, dtype=bool)
    while alive.any():
        idx = np.flatnonzero(alive)
        actions = np.asarray(algo.act(obs[idx], deterministic=deterministic))
        for j, i in enumerate(idx):
            o, r, terminated, truncated, _ = envs[i].step(actions[j])
            obs[i] = o
            returns[i] += r
            if terminated or truncated:
                alive[i] = False
    for env in envs:
        env.close()
    return returns
