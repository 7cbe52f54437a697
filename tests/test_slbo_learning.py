"""SLBO at the paper's settings on a real task (slow: 5 stages took ~40 minutes on the shared
2-core machine in the curated runs; `make test-slow`)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import algos
from harness.record.evaluation import evaluate
from harness.tasks import get_task


@pytest.mark.slow
def test_slbo_learns_swimmer_in_five_stages():
    """Planted bugs that fail it: random play; an SLBO whose policy never learns from the model."""
    torch.set_num_threads(1)
    torch.manual_seed(0)  # seeded as the harness seeds a run
    np.random.seed(0)
    cls, settings = algos.get("slbo")
    task = get_task("swimmer")
    algo = cls(task, settings, seed=0)
    algo.learn(50_000)  # five stages at the paper's settings
    returns = evaluate(algo, task, seed=0, episodes=10, deterministic=False)
    # Today's code at 50k (results/curated/figure1-100k/runs/swimmer): SLBO seeds 0-2 at 21, 92, 94,
    # random play at most +1.0 in all 21 of its evaluations: 10 is half the weakest seed, 10x random's best.
    assert returns.mean() > 10.0, returns.mean()
