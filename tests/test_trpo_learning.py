"""TRPO learns the toy `point` task (fast: ~10 s)."""

from __future__ import annotations

import pytest
import torch

from algos.trpo import TRPO, ModelFreeTRPOSettings
from harness.runner import evaluate
from harness.tasks import get_task

torch.set_num_threads(1)


@pytest.mark.parametrize("seed", [0, 1])
def test_trpo_learns_point(seed):
    algo = TRPO(get_task("point"), ModelFreeTRPOSettings(), seed=seed)
    algo.learn(40_000)  # 10 updates of 4000 samples
    rows = algo.pop_diagnostics()
    assert len(rows) == 10 and algo.samples == 40_000
    # Random play earns ~-40 and driving straight to the origin ~-3 to -5; -15 is out of random
    # play's reach and means the mean action covers most of the way to the origin.
    assert evaluate(algo, get_task("point"), seed=0, episodes=10, deterministic=True).mean() > -15.0
