"""A run's evaluations and diagnostics in Weights & Biases, beside its CSVs (which stay the record).

`harness run --wandb` logs, for each run of the grid, the scalars `--tensorboard` writes
(`eval/return_mean`, `eval/return_std`, `eval/det_return_mean`, `eval/det_return_std`, and
`diagnostics/<column>`), against real environment samples (`samples`, the x axis of every
chart). The W&B run is named by the run's directory (task/algo[@variant]/seed<N>), grouped by its
grid (the results folder's name), and its config is the run's spec and resolved settings, as
config.json records them. Its files go into the run's directory (`<run>/wandb/`); a resumed run
continues the same W&B run (its id is the run's result hash and directory).

`WANDB_MODE=offline` logs without an account or a network (`wandb sync` uploads later): that is
how the tests run it. The project is `WANDB_PROJECT`, else `harness`. An optional extra:
`pip install -e '.[wandb]'`.
"""

from __future__ import annotations

import errno
import hashlib
import math
import numbers
import os
from pathlib import Path
from typing import Any, Iterable

import numpy as np

INSTALL = "pip install -e '.[wandb]'"
PROJECT = "harness"


def missing() -> str | None:
    """Why W&B cannot log here (the package is not installed), or None."""
    try:
        import wandb  # noqa: F401
    except ImportError:
        return f"--wandb needs the optional wandb extra: {INSTALL}"
    return None


def run_id(run_dir: Path, result_hash: str) -> str:
    """The W&B run's id: the same for every attempt of one run, so a resume continues it."""
    return hashlib.sha256(f"{Path(run_dir).resolve()}\0{result_hash}".encode()).hexdigest()[:16]


class WandbLog:
    """One run's W&B run: the same scalars as `harness.running.tensorboard.ScalarLog`, same methods."""

    def __init__(self, run_dir: Path, name: str, group: str, config: dict[str, Any], result_hash: str) -> None:
        problem = missing()
        if problem:  # the run fails saying what to install, not with an import error
            raise ImportError(problem)
        import wandb

        from harness.record import results

        where = Path(run_dir) / "wandb"
        if where.is_symlink():  # W&B writes its own files: never through a link planted in a run
            raise results.UnsafeFile(errno.ELOOP, "is a symbolic link; refusing to follow it", str(where))
        where.mkdir(exist_ok=True)
        self.run = wandb.init(
            project=os.environ.get("WANDB_PROJECT", PROJECT),
            name=name,
            group=group,
            config=config,
            dir=str(run_dir),
            id=run_id(run_dir, result_hash),
            resume="allow",
            reinit="create_new",
            settings=wandb.Settings(console="off", silent=True, x_disable_stats=True),
        )
        self.run.define_metric("samples")
        self.run.define_metric("*", step_metric="samples")

    def evaluation(self, steps: int, stochastic: np.ndarray, deterministic: np.ndarray) -> None:
        """One evaluation: the returns of its episodes with sampled actions and with the mean action."""
        row: dict[str, float] = {"samples": steps}
        for name, returns in (("return", stochastic), ("det_return", deterministic)):
            row[f"eval/{name}_mean"] = float(np.mean(returns))
            row[f"eval/{name}_std"] = float(np.std(returns))
        self.run.log(row)

    def diagnostics(self, rows: Iterable[dict[str, Any]]) -> None:
        """Diagnostics rows as the algorithm logged them (each with its `samples`)."""
        for row in rows:
            values = {
                f"diagnostics/{key}": float(value)
                for key, value in row.items()
                if key != "samples" and not isinstance(value, bool) and isinstance(value, numbers.Real) and math.isfinite(value)
            }
            if values:
                self.run.log({"samples": int(row.get("samples", 0)), **values})

    def close(self) -> None:
        self.run.finish()
