"""What most tests begin from: a tiny grid on the toy task, run serially in seconds, and the files
of a run made by hand."""

from __future__ import annotations

from pathlib import Path


def grid(
    algo: str = "random", *more: str, steps: int = 1000, every: int = 500, episodes: int = 2, task: str = "point"
) -> list[str]:
    """`harness run`'s arguments for a tiny serial grid of one seed on one task; `more` after them."""
    return [
        *("run", "--algos", algo, "--envs", task, "--steps", str(steps), "--eval-every", str(every)),
        *("--eval-episodes", str(episodes), "--executor", "serial", *more),
    ]


def checkpoint(run_dir: Path, result_hash: str) -> Path:
    """A checkpoint.pt of the run of `result_hash` with every key a checkpoint holds, and no state:
    what the plan reads (a resume), not what a run could load."""
    import torch

    from harness.running.checkpoints import CHECKPOINT_KEYS

    empty = {"hash": result_hash, "algo": {}, "eval_rows": 0, "diagnostics_rows": 0, "wall_time": 0.0, "eval_csv": {}}
    empty["diagnostics_csv"] = {}
    assert set(empty) == set(CHECKPOINT_KEYS)
    path = Path(run_dir) / "checkpoint.pt"
    torch.save(empty, path)
    return path
