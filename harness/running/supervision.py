"""What every executor's driver does the same way while runs execute elsewhere (a process pool's
workers, a Dask cluster's): watch for stalls on its own monotonic clock, say why runs stopped when
the grid is interrupted, and record a run's failure or stall in its status and in the progress.
The backends differ only in how they submit, poll and cancel (`harness.running.executor`,
`harness.running.dask_cluster`)."""

from __future__ import annotations

import contextlib
import time
from pathlib import Path
from typing import Any

from harness.record import results
from harness.running.stopping import DiskFull, Terminated


class StallWatch:
    """Which running runs made no progress for `timeout` seconds of this process's monotonic clock.
    A run's progress mark (`results.last_progress`) is compared for change only, never with a
    clock, so a jump of the wall clock neither stalls a healthy run nor hides a hung one."""

    def __init__(self, timeout: float) -> None:
        self.timeout = timeout
        self.moved: dict[str, tuple[Any, float]] = {}  # run -> (its last progress mark, when it changed)

    def stalled(self, name: str, run_dir: Path, status: dict[str, Any] | None) -> bool:
        """Whether the run, running by its status, has made no progress for the timeout."""
        if not status or status.get("state") != results.State.RUNNING:
            return False
        now = time.monotonic()
        mark = results.last_progress(run_dir, status)
        seen = self.moved.get(name)
        if seen is None or seen[0] != mark:
            self.moved[name] = (mark, now)
            return False
        return now - seen[1] >= self.timeout

    def check_due(self, last: float) -> bool:
        """Whether a check is due after the one at `last` (monotonic): every 5 s, or a quarter of
        a short timeout."""
        return time.monotonic() - last >= min(5.0, self.timeout / 4)


def record_stall(run_dir: Path, name: str, timeout: float, fate: str, progress) -> None:
    """A stalled run: `fate` says what became of its worker; the command that resumes it."""
    error = (
        f"stalled: no progress for {timeout:.0f}s (--stall-timeout); {fate}; "
        "rerun the same command to resume it from its checkpoint"
    )
    with contextlib.suppress(OSError):
        results.write_status(run_dir, results.State.STALLED, error=error)
    progress.record({"run": name, "state": results.State.STALLED, "error": error})


def record_failure(run_dir: Path, name: str, error: str, progress, disk_full: bool = False) -> dict[str, Any]:
    """A run that failed outside its own process (its worker died, its result was lost): said in
    its status (where the disk allows) and in the progress; its summary."""
    with contextlib.suppress(OSError):  # the disk may be full
        results.write_status(run_dir, results.State.FAILED, error=error)
    summary = {"run": name, "state": results.State.FAILED, "error": error, "disk_full": disk_full}
    progress.record(summary)
    return summary


def interruption(e: BaseException) -> str:
    """Why the runs in flight stopped, as their status says it."""
    if isinstance(e, DiskFull):
        return "stopped: the disk is full"
    if type(e).__name__ == "SchedulerLost":
        return "interrupted: the Dask scheduler was lost"
    return f"interrupted ({'SIGTERM' if isinstance(e, Terminated) else 'Ctrl-C'})"


def mark_interrupted(run_dirs: list[Path], why: str, unlocked_only: bool = False) -> None:
    """Mark the runs still recorded as running interrupted (`unlocked_only`: those no process
    holds any more, where their workers may still be marking their own)."""
    for run_dir in run_dirs:
        status = results.read_status(run_dir)
        if status and status.get("state") == results.State.RUNNING and not (unlocked_only and results.is_locked(run_dir)):
            with contextlib.suppress(OSError):  # a full disk may refuse this too
                results.write_status(run_dir, results.State.INTERRUPTED, error=why)
