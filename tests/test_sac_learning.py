"""SAC learns the toy `point` task (well under a minute on one thread)."""

from __future__ import annotations

import pytest
import torch

from algos.sac import SAC, SACSettings
from harness.record.evaluation import evaluate
from harness.tasks import get_task

# heavy (`make test-fast` skips them): learning checks (tens of seconds).
pytestmark = pytest.mark.heavy

torch.set_num_threads(1)


def test_sac_learns_point():
    """Planted bugs that fail it: random play (-40); a SAC with a third fewer updates (stopped at 3000 steps: -8)."""
    task = get_task("point")
    # 64-64 Q networks instead of 256-256: the 2-D task does not need them and the check runs ~10x
    # faster; everything else is the default setting.
    agent = SAC(task, SACSettings(learning_starts=1000, q_hidden=[64, 64]), seed=0)
    agent.learn(4000)  # 80 episodes of 50 steps, 3000 gradient steps
    score = evaluate(agent, task, seed=0, episodes=10, deterministic=True).mean()
    # Today's code, seeds 0, 1: -5.3, -4.7 after 4000 steps, -8.0 after 3000, -20 after 2000 (random
    # play -40): -7 needs the whole run's learning.
    assert score > -7.0, f"mean return {score:.1f}"


def test_sac_v1_learns_point():
    """Planted bugs that fail it: random play (-40); a sac-v1 with a third fewer updates (3000 steps: -5.3)."""
    from algos.sac_v1 import SACv1, SACv1Settings

    task = get_task("point")
    # The point task is outside the SAC paper's reward-scale table; 5 (its locomotion value) is set
    # explicitly. Same reduced Q (and V) size and budget as the `sac` check above.
    settings = SACv1Settings(learning_starts=1000, q_hidden=[64, 64], value_hidden=[64, 64], reward_scale=5.0)
    agent = SACv1(task, settings, seed=0)
    agent.learn(4000)
    score = evaluate(agent, task, seed=0, episodes=10, deterministic=True).mean()
    # Today's code, seed 0: -4.2 after 4000 steps, -5.3 after 3000, -12.9 after 2000 (random play -40).
    assert score > -5.0, f"mean return {score:.1f}"
