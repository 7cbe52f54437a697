"""A run's evaluations and diagnostics as TensorBoard scalars, beside its CSVs (which stay the record).

`harness run --tensorboard` writes an event file into each run directory as the run learns, every
point flushed at once, so `tensorboard --logdir RESULTS` shows every run of a grid live, named by
its directory (task/algo[@variant]/seed<N>). The x axis is real environment samples, as in the
CSVs. Tags: `eval/return_mean`, `eval/return_std`, `eval/det_return_mean`, `eval/det_return_std`
(sampled actions and the mean action), and `diagnostics/<column>` for each numeric column of
diagnostics.csv. The writer is the `tensorboard` package's (through torch.utils.tensorboard), an
optional extra: `pip install -e '.[tensorboard]'`.
"""

from __future__ import annotations

import math
import numbers
from pathlib import Path
from typing import Any, Iterable

import numpy as np

INSTALL = "pip install -e '.[tensorboard]'"


def missing() -> str | None:
    """Why TensorBoard scalars cannot be written here (the package is not installed), or None."""
    try:
        import tensorboard  # noqa: F401
    except ImportError:
        return f"--tensorboard needs the optional tensorboard extra: {INSTALL}"
    return None


class ScalarLog:
    """One run's TensorBoard event file. `purge_step`: a resumed run's first step; events a previous
    attempt wrote at or after it are hidden (that attempt's progress past its checkpoint is redone)."""

    def __init__(self, run_dir: Path, purge_step: int = 0) -> None:
        problem = missing()
        if problem:  # the run fails saying what to install, not with torch's import error
            raise ImportError(problem)
        from torch.utils.tensorboard import SummaryWriter

        self.writer = SummaryWriter(log_dir=str(run_dir), purge_step=purge_step)

    def evaluation(self, steps: int, stochastic: np.ndarray, deterministic: np.ndarray) -> None:
        """One evaluation: the returns of its episodes with sampled actions and with the mean action."""
        for name, returns in (("return", stochastic), ("det_return", deterministic)):
            self.writer.add_scalar(f"eval/{name}_mean", float(np.mean(returns)), steps)
            self.writer.add_scalar(f"eval/{name}_std", float(np.std(returns)), steps)
        self.writer.flush()

    def diagnostics(self, rows: Iterable[dict[str, Any]]) -> None:
        """Diagnostics rows as the algorithm logged them (each with its `samples`)."""
        for row in rows:
            steps = int(row.get("samples", 0))
            for key, value in row.items():
                if key == "samples" or isinstance(value, bool) or not isinstance(value, numbers.Real):
                    continue
                if math.isfinite(value):  # an empty-window NaN (no episode ended) is no point
                    self.writer.add_scalar(f"diagnostics/{key}", float(value), steps)
        self.writer.flush()

    def close(self) -> None:
        self.writer.close()
