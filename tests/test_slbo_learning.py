"""SLBO at the paper's settings on a real task (slow: ~5 minutes; `make test-slow`)."""

from __future__ import annotations

import pytest
import torch

import algos
from harness.runner import evaluate
from harness.tasks import get_task


@pytest.mark.slow
def test_slbo_learns_swimmer_in_three_stages():
    torch.set_num_threads(1)
    cls, settings = algos.get("slbo")
    task = get_task("swimmer")
    algo = cls(task, settings, seed=0)
    algo.learn(30_000)  # three stages at the paper's settings
    returns = evaluate(algo, task, seed=0, episodes=10, deterministic=False)
    # Random play scores -2 ± 1 over 500 steps (results/curated); 30 needs a policy that swims
    # forward, far below the ~80-160 SLBO reached at 30k in the curated runs.
    assert returns.mean() > 30.0, returns.mean()
