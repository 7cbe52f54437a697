"""SAC learns the toy `point` task (well under a minute on one thread)."""

from __future__ import annotations

import torch

from algos.sac import SAC, SACSettings
from harness.runner import evaluate
from harness.tasks import get_task

torch.set_num_threads(1)


def test_sac_learns_point():
    task = get_task("point")
    # 64-64 Q networks instead of 256-256: the 2-D task does not need them and the check runs ~10x
    # faster; everything else is the default setting.
    agent = SAC(task, SACSettings(learning_starts=1000, q_hidden=[64, 64]), seed=0)
    agent.learn(4000)  # 80 episodes of 50 steps, 3000 gradient steps
    score = evaluate(agent, task, seed=0, episodes=10, deterministic=True).mean()
    # Random play scores ~ -40 and driving straight to the origin ~ -3 to -5; a 10-episode mean
    # above -15 needs a policy that heads to the origin and stays near it, far out of random reach.
    assert score > -15.0, f"mean return {score:.1f}"


def test_sac_v1_learns_point():
    from algos.sac_v1 import SACv1, SACv1Settings

    task = get_task("point")
    # The point task is outside the SAC paper's reward-scale table; 5 (its locomotion value) is set
    # explicitly. Same reduced Q (and V) size and budget as the `sac` check above.
    settings = SACv1Settings(learning_starts=1000, q_hidden=[64, 64], value_hidden=[64, 64], reward_scale=5.0)
    agent = SACv1(task, settings, seed=0)
    agent.learn(4000)
    score = evaluate(agent, task, seed=0, episodes=10, deterministic=True).mean()
    # The same bar as for `sac`: random play ~ -40, heading to the origin and staying ~ -3 to -5.
    assert score > -15.0, f"mean return {score:.1f}"
