"""The driver of every executor whose runs execute elsewhere (a process pool's workers, a Dask
cluster's): one `Supervisor` loop that collects what the runs became, says their notes, watches for
stalls on its own monotonic clock, ticks the progress, and on Ctrl-C, SIGTERM, a full disk or a lost
scheduler stops the runs in flight and says why. A `Backend` only starts runs, tells what became of
them, and stops them (`harness.running.executor`: the process pool; `harness.running.dask_cluster`:
Dask and Slurm); what a lost worker costs a run is the backend's own rule."""

from __future__ import annotations

import contextlib
import time
from pathlib import Path
from typing import Any, Protocol

from harness.record import results
from harness.running.plan import Entry
from harness.running.stopping import DiskFull, SchedulerLost, Terminated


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


def failure(run_dir: Path, name: str, error: str, disk_full: bool = False) -> dict[str, Any]:
    """The summary of a run that failed outside its own process (its worker died, its result was
    lost), said in its status where the disk allows."""
    with contextlib.suppress(OSError):  # the disk may be full
        results.write_status(run_dir, results.State.FAILED, error=error)
    return {"run": name, "state": results.State.FAILED, "error": error, "disk_full": disk_full}


def interruption(e: BaseException) -> str:
    """Why the runs in flight stopped, as their status says it."""
    if isinstance(e, DiskFull):
        return "stopped: the disk is full"
    if isinstance(e, SchedulerLost):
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


class Backend(Protocol):
    """What an executor does itself; the `Supervisor` does the rest."""

    def begin(self) -> None:
        """Start (or queue) every run."""

    def pending(self) -> bool:
        """Whether a run is not yet settled."""

    def poll(self, seconds: float) -> list[dict[str, Any]]:
        """Wait up to `seconds`; the summaries of the runs settled since (finished, failed, ...).
        A run to start again (its worker lost) is started again here. May raise SchedulerLost."""

    def in_flight(self) -> list[Entry]:
        """The runs submitted and not settled (whose notes are said as they come)."""

    def began(self, entry: Entry, status: dict[str, Any]) -> bool:
        """Whether the run began under this backend (its status is this grid's, not an older one's)."""

    def running(self) -> int:
        """How many runs are running now, for the progress line."""

    def leave(self, entry: Entry, status: dict[str, Any]) -> str | None:
        """Stop a stalled run: what became of its worker (for its status), or None where it is not
        this backend's to stop (it is then watched on)."""

    def stop(self) -> tuple[list[Path], bool]:
        """Ctrl-C, SIGTERM, a full disk or a lost scheduler: stop every run. The run directories
        in flight, and whether only those no process holds are to be marked (their workers may be
        marking their own)."""

    def close(self) -> None:
        """After the loop, whatever its end."""


class Supervisor:
    """One loop for every backend: collect, say notes, leave stalled runs, tick; stop on interruption."""

    def __init__(self, backend: Backend, progress, timeout: float) -> None:
        self.backend, self.progress, self.timeout = backend, progress, timeout
        self.stalls = StallWatch(timeout)

    def run(self) -> None:
        backend = self.backend
        last_check = time.monotonic()
        try:
            backend.begin()
            while backend.pending():
                for summary in backend.poll(1.0):
                    self.progress.record(summary)
                    if summary.get("disk_full"):
                        raise DiskFull(summary["error"])
                in_flight = backend.in_flight()
                self.progress.poll_notes([e.spec for e in in_flight])
                if self.stalls.check_due(last_check):
                    last_check = time.monotonic()
                    self.leave_stalled(in_flight)
                self.progress.tick(backend.running())
        except (KeyboardInterrupt, DiskFull, SchedulerLost) as e:
            dirs, unlocked_only = backend.stop()
            mark_interrupted(dirs, interruption(e), unlocked_only)
            raise
        finally:
            backend.close()

    def leave_stalled(self, in_flight: list[Entry]) -> None:
        """Runs with no progress for the timeout (this clock) are reported stalled; the backend stops them."""
        for entry in in_flight:
            status = results.read_status(entry.run_dir)
            if not status or not self.backend.began(entry, status):
                continue  # not begun here (queued ahead, or an older grid's)
            if not self.stalls.stalled(entry.name, entry.run_dir, status):
                continue
            fate = self.backend.leave(entry, status)
            if fate is not None:
                record_stall(entry.run_dir, entry.name, self.timeout, fate, self.progress)
