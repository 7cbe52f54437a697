"""SLBO at the paper's settings on a real task (slow: ~6 minutes; `make test-slow`)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import algos
from harness.runner import evaluate
from harness.tasks import get_task


@pytest.mark.slow
def test_slbo_learns_swimmer_in_five_stages():
    torch.set_num_threads(1)
    torch.manual_seed(0)  # seeded as the harness seeds a run
    np.random.seed(0)
    cls, settings = algos.get("slbo")
    task = get_task("swimmer")
    algo = cls(task, settings, seed=0)
    algo.learn(50_000)  # five stages at the paper's settings
    returns = evaluate(algo, task, seed=0, episodes=10, deterministic=False)
    # Random play scores -2 ± 1 over 500 steps (results/curated); 50 needs a policy that swims
    # forward steadily. (The curated SLBO runs were at 150-173 by 50k; this is a floor, not a fit.)
    assert returns.mean() > 50.0, returns.mean()
