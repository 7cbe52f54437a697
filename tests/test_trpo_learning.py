"""TRPO learns the toy `point` task (fast: ~10 s)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from algos.trpo import TRPO, TRPOSettings
from harness.tasks import get_task

torch.set_num_threads(1)


def mean_action_return(algo: TRPO, episodes: int = 10, seed: int = 10_000) -> float:
    env = get_task("point").make_env()
    returns = []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        total, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(algo.act(obs, deterministic=True))
            total += reward
            done = terminated or truncated
        returns.append(total)
    return float(np.mean(returns))


@pytest.mark.parametrize("seed", [0, 1])
def test_trpo_learns_point(seed):
    algo = TRPO(get_task("point"), TRPOSettings(), seed=seed)
    algo.learn(40_000)  # 10 updates of 4000 samples
    rows = algo.pop_diagnostics()
    assert len(rows) == 10 and algo.samples == 40_000
    # Random play earns ~-40 and driving straight to the origin ~-3 to -5; -15 is out of random
    # play's reach and means the mean action covers most of the way to the origin.
    assert mean_action_return(algo) > -15.0
