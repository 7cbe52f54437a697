"""The results layout: one directory per run, named by its grid coordinates.

    <out>/<task>/<algo>[@<variant>]/seed<N>/
        config.json       resolved settings, versions, code revision, result hash
        status.json       state (running | finished | failed | interrupted), steps, last return
        checkpoint.pt     while unfinished: everything needed to continue (removed when finished)
        eval.csv          one tidy row per evaluation
        diagnostics.csv   one row per algorithm iteration (losses, KL, model error, ...)
        run.log           the worker's output

status.json and config.json are written atomically (temp file + rename); CSV rows are appended
and flushed as they come.
"""

from __future__ import annotations

import csv
import json
import os
import time
from pathlib import Path
from typing import Any, Iterable

STATUS = "status.json"
CONFIG = "config.json"
EVAL_CSV = "eval.csv"
DIAGNOSTICS_CSV = "diagnostics.csv"
LOG = "run.log"
CHECKPOINT = "checkpoint.pt"
LOCK = ".lock"

EVAL_COLUMNS = [
    "algo", "task", "seed", "variant", "steps", "wall_time",
    "return_mean", "return_std", "det_return_mean", "det_return_std", "episodes",
]


def write_json_atomic(path: Path, data: dict[str, Any]) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "w") as f:
        json.dump(data, f, indent=2, sort_keys=True, default=str)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def read_json(path: Path) -> dict[str, Any] | None:
    try:
        with open(path) as f:
            return json.load(f)
    except (FileNotFoundError, json.JSONDecodeError):
        return None


def read_status(run_dir: Path) -> dict[str, Any] | None:
    return read_json(run_dir / STATUS)


def write_status(run_dir: Path, state: str, **fields: Any) -> None:
    old = read_status(run_dir) or {}
    write_json_atomic(run_dir / STATUS, {**old, **fields, "state": state, "updated": time.time()})


class CsvAppender:
    """Append dict rows to a CSV, flushing each; a row with new keys rewrites the header."""

    def __init__(self, path: Path, columns: list[str] | None = None) -> None:
        self.path = path
        self.columns = list(columns) if columns else []
        self.rows_written = 0

    def keep_first(self, n_rows: int) -> None:
        """Resuming from a checkpoint: drop rows written after it."""
        rows = read_csv(self.path)[:n_rows] if self.path.exists() else []
        if rows and not self.columns:
            self.columns = list(rows[0])
        if self.columns:
            self._rewrite(rows)
        self.rows_written = len(rows)

    def _rewrite(self, rows: list[dict[str, Any]]) -> None:
        tmp = self.path.with_name(f".{self.path.name}.tmp")
        with open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=self.columns, extrasaction="ignore")
            w.writeheader()
            w.writerows(rows)
        os.replace(tmp, self.path)

    def append(self, rows: Iterable[dict[str, Any]]) -> None:
        rows = list(rows)
        if not rows:
            return
        new = [k for r in rows for k in r if k not in self.columns]
        if new or not self.path.exists():
            old = read_csv(self.path) if self.path.exists() else []
            self.columns += list(dict.fromkeys(new))
            self._rewrite(old)
        with open(self.path, "a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=self.columns, extrasaction="ignore")
            w.writerows(rows)
            f.flush()
        self.rows_written += len(rows)


class RunLock:
    """An exclusive lock on a run directory (flock): two `harness run` processes never run one run
    at once, and a process that dies releases it (the kernel drops the lock with the process)."""

    def __init__(self, run_dir: Path) -> None:
        self.path = run_dir / LOCK
        self.file = None

    def acquire(self) -> bool:
        import fcntl

        self.file = open(self.path, "a+")
        try:
            fcntl.flock(self.file.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self.file.close()
            self.file = None
            return False
        self.file.seek(0)
        self.file.truncate()
        self.file.write(f"{os.getpid()}\n")
        self.file.flush()
        return True

    def release(self) -> None:
        if self.file is not None:
            self.file.close()  # closing drops the flock
            self.file = None


def is_locked(run_dir: Path) -> bool:
    """Whether a live process holds the run's lock (without taking it or writing anything)."""
    import fcntl

    try:
        f = open(run_dir / LOCK)
    except FileNotFoundError:
        return False
    with f:
        try:
            fcntl.flock(f.fileno(), fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        fcntl.flock(f.fileno(), fcntl.LOCK_UN)
        return False


def read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def find_runs(out: Path) -> list[Path]:
    """Every run directory (one holding a config.json) below `out`, sorted."""
    return sorted(p.parent for p in Path(out).glob(f"**/{CONFIG}"))
