"""TRPO learns the toy `point` task (fast: ~10 s)."""

from __future__ import annotations

import pytest
import torch

from algos.trpo import TRPO, ModelFreeTRPOSettings
from harness.record.evaluation import evaluate
from harness.tasks import get_task

# heavy (`make test-fast` skips them): learning checks (tens of seconds).
pytestmark = pytest.mark.heavy

torch.set_num_threads(1)


@pytest.mark.parametrize("seed", [0, 1])
def test_trpo_learns_point(seed):
    """Planted bugs that fail it: a quarter of the KL limit (max_kl 0.0025: -4.8 to -5.1 after 10
    updates), no value fit (its error stays at 3.0-3.2), random play (-40). One CG iteration fails
    seed 0 (-4.1) only; tests/test_trpo_parts.py's natural-gradient step test catches it exactly."""
    algo = TRPO(get_task("point"), ModelFreeTRPOSettings(), seed=seed)
    algo.learn(40_000)  # 10 updates of 4000 samples
    rows = algo.pop_diagnostics()
    assert len(rows) == 10 and algo.samples == 40_000
    # Today's code, seeds 0-2: -3.0, -2.7, -2.7 after 10 updates (driving straight to the origin:
    # about -3); -4 is out of reach of a policy that learns at a quarter of TRPO's pace.
    score = evaluate(algo, get_task("point"), seed=0, episodes=10, deterministic=True).mean()
    assert score > -4.0, score
    # The value fit: its mean squared error on the last batch is 0.49 on seeds 0 and 1 (3.0-3.2 unfitted).
    assert rows[-1]["value_loss"] < 1.0, rows[-1]["value_loss"]
