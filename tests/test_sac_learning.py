"""SAC learns the toy `point` task (well under a minute on one thread)."""

from __future__ import annotations

import numpy as np
import torch

from algos.sac import SAC, SACSettings
from harness.tasks import get_task

torch.set_num_threads(1)


def _evaluate(agent: SAC, episodes: int = 10) -> float:
    """Mean return of the mean action (tanh of the Gaussian mean), fixed start states."""
    env = agent.task.make_env()
    returns = []
    for i in range(episodes):
        obs, _ = env.reset(seed=10_000 + i)
        total, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(agent.act(obs, deterministic=True))
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    return float(np.mean(returns))


def test_sac_learns_point():
    task = get_task("point")
    # 64-64 Q networks instead of 256-256: the 2-D task does not need them and the check runs ~10x
    # faster; everything else is the default setting.
    agent = SAC(task, SACSettings(learning_starts=1000, q_hidden=[64, 64]), seed=0)
    agent.learn(4000)  # 80 episodes of 50 steps, 3000 gradient steps
    score = _evaluate(agent)
    # Random play scores ~ -40 and driving straight to the origin ~ -3 to -5; a 10-episode mean
    # above -15 needs a policy that heads to the origin and stays near it, far out of random reach.
    assert score > -15.0, f"mean return {score:.1f}"
