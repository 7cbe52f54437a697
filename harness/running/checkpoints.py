"""A run's checkpoint: written atomically, read without running pickled code, and, when it cannot be
used, told in the same words by the run that finds it, the plan's dry run and `harness status`.

`checkpoint.pt` holds the algorithm's whole state and the run's CSVs as they were (`CHECKPOINT_KEYS`).
An unfinished run resumes from it; a finished run that keeps it grows from it to a larger budget.
"""

from __future__ import annotations

import errno
import os
import shutil
import stat
import zipfile
from pathlib import Path
from typing import Any

from harness.record import results

# The keys a checkpoint holds, and their types.
CHECKPOINT_KEYS = {
    "hash": str,
    "algo": dict,
    "eval_rows": int,
    "diagnostics_rows": int,
    "wall_time": (int, float),
    "eval_csv": dict,
    "diagnostics_csv": dict,
}

# What happens to an unfinished run's unusable checkpoint, and to a finished run's: the fix.
RESUME_FIX = "the run's next `harness run` keeps it aside (under another name) and starts the run over"
GROW_FIX = "the run cannot grow from it (run a larger budget in another --out); `harness prune {run_dir}` drops it"


def save(run_dir: Path, state: dict[str, Any]) -> None:
    """Atomically: write beside, then rename over the old checkpoint."""
    import torch

    try:
        with results.atomic_file(run_dir / results.CHECKPOINT, "wb") as f:
            torch.save(state, f)
    except RuntimeError as e:
        # torch reports a failed write as a RuntimeError; a full disk must read as one.
        cause = e.__cause__ or e.__context__
        if results.disk_full(cause):
            raise cause from None
        if shutil.disk_usage(run_dir).free < 1 << 20:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(run_dir / results.CHECKPOINT)) from e
        raise


def _read(path: Path, lazy: bool) -> tuple[dict[str, Any] | None, str | None]:
    """(the checkpoint, None) or (None, what is wrong with the file, as words after its name).
    `lazy`: its tensors are mapped, not read (a reader looking at many runs' checkpoints)."""
    import torch

    try:
        if lazy:  # torch maps only a path: one that is not a regular file is refused first
            if not stat.S_ISREG(os.lstat(path).st_mode):
                return None, "is not a regular file"
            ckpt = torch.load(str(path), weights_only=True, mmap=True)
        else:
            with results.open_regular(path, "rb") as f:  # never a FIFO or a link planted there
                ckpt = torch.load(f, weights_only=True)
    except Exception as e:  # noqa: BLE001 - corrupt, or code that weights_only refuses to run
        if "weights_only" in str(e) and _is_zip(path):
            return None, "holds pickled code or objects, which torch.load(weights_only=True) refuses"
        return None, "is not a checkpoint torch can read (damaged, or another kind of file)"
    if not isinstance(ckpt, dict):
        return None, f"holds a {type(ckpt).__name__}, not a checkpoint"
    return ckpt, None


def _is_zip(path: Path) -> bool:
    """Whether the file is a zip archive, as torch.save writes: one that weights_only refuses is
    then a real checkpoint holding pickled objects, not a damaged file."""
    try:
        with results.open_regular(path, "rb") as f:
            return zipfile.is_zipfile(f)
    except OSError:
        return False


def check_structure(ckpt: dict[str, Any]) -> None:
    """Raises ValueError when a checkpoint lacks one of `CHECKPOINT_KEYS` or holds another type there."""
    for key, types_ in CHECKPOINT_KEYS.items():
        if key not in ckpt:
            raise ValueError(f"it has no {key!r}")
        if not isinstance(ckpt[key], types_) or isinstance(ckpt[key], bool):
            raise ValueError(f"its {key!r} is {type(ckpt[key]).__name__}")


def _unusable(ckpt: dict[str, Any], hashes: tuple[str, ...]) -> str | None:
    """What makes a checkpoint that torch read unusable to a run of `hashes[0]` (or extending the
    finished run of another of `hashes`): another run's, or the wrong structure; None when usable."""
    if ckpt.get("hash") not in hashes:
        return f"is of another run (result hash {ckpt.get('hash')!r:.40}, this run's is {hashes[0]})"
    try:
        check_structure(ckpt)
    except ValueError as e:
        return f"has the wrong structure ({e})"
    return None


def problem(run_dir: Path, *hashes: str) -> str | None:
    """What makes the run's checkpoint.pt unusable to a run of result hash `hashes[0]` (or of the
    finished run of another of `hashes` that it extends), as words after the file's name; None
    when it is usable or there is none. Read lazily, nothing moved: for the plan and the readers."""
    path = Path(run_dir) / results.CHECKPOINT
    if not os.path.lexists(path):
        return None
    ckpt, why = _read(path, lazy=True)
    return why or _unusable(ckpt, hashes)


def told(run_dir: Path, why: str, finished: bool) -> str:
    """An unusable checkpoint as the plan and `harness status` tell it, with what fixes it: a
    finished run's kept one, or an unfinished run's (what it would resume from)."""
    if finished:
        return f"its kept {results.CHECKPOINT} {why}; {GROW_FIX.format(run_dir=results.shown(Path(run_dir)))}"
    return f"its {results.CHECKPOINT} {why}; {RESUME_FIX}"


def status_problem(run_dir: Path, status: dict[str, Any]) -> str | None:
    """`harness status`'s word on a run's checkpoint, or None: a run that is running has read its
    own; any other run's is looked at as the plan would when the run is next asked for."""
    if status.get("state") == results.State.RUNNING and results.is_locked(Path(run_dir)):
        return None
    recorded = status.get("hash")
    why = problem(run_dir, recorded) if recorded else None
    return told(run_dir, why, finished=status.get("state") == results.State.FINISHED) if why else None


def load(run_dir: Path, result_hash: str, extends: str | None = None) -> tuple[dict[str, Any] | None, str | None]:
    """(the run's checkpoint if it is one of this very run, or of the finished run of hash
    `extends` that it extends; a note); loaded without executing pickled code. One that cannot be
    used is set aside (never deleted) and the note says so, in `problem`'s words."""
    path = run_dir / results.CHECKPOINT
    if not os.path.lexists(path):
        return None, None
    ckpt, why = _read(path, lazy=False)
    hashes = (result_hash,) if extends is None else (result_hash, extends)
    why = why or _unusable(ckpt, hashes)
    tag = "bad"
    if ckpt is not None and ckpt.get("hash") not in hashes:  # another run's (copied here): kept under its hash
        tag = "hash-" + "".join(c for c in str(ckpt.get("hash")) if c.isalnum())[:40]
    if why:
        aside = results.set_aside(path, tag)
        return None, f"{results.CHECKPOINT} {why}; kept as {aside.name}; the run starts over"
    return ckpt, None


def non_finite(state: Any, path: str = "") -> str | None:
    """The first floating-point tensor in a state dict holding NaN/inf, by its key path."""
    import torch

    if isinstance(state, torch.Tensor):
        return path if state.is_floating_point() and not torch.isfinite(state).all() else None
    if isinstance(state, dict):
        items = state.items()
    elif isinstance(state, (list, tuple)):
        items = enumerate(state)
    else:
        return None
    for k, v in items:
        found = non_finite(v, f"{path}.{k}" if path else str(k))
        if found:
            return found
    return None
