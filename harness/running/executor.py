"""Execute a plan (`harness.running.plan.Plan`): its runs on a process pool, serially, or on a Dask
cluster (`harness.running.dask_cluster`); the plan decided what each run needs, the executor does it.

- Each run's worker receives its plan entry and carries it out (`harness.running.runner.execute_run`):
  finished runs are skipped; with `force`, a finished run of other settings is kept beside the
  new one as `seed<N>.replaced-<time>`, never overwritten.
- Workers are spawned (forking after torch has run can hang), limited to their runs' threads,
  ignore SIGINT, and receive plain data for the module-level `runner.execute_run`.
- One hard crash (segfault, os._exit, kill -9) breaks the whole pool: the runs in flight are
  resubmitted on a fresh pool, runs that were in flight one at a time; one that crashes again
  alone is failed.
- A run that makes no progress for the stall timeout (on the monotonic clock) is reported
  stalled and its worker stopped; the grid goes on.
- Ctrl-C (or SIGTERM) cancels pending runs, stops the workers and marks their runs interrupted.
- Workers die with the driver (Linux: a parent-death signal; elsewhere a watchdog thread), so a
  driver killed with kill -9 leaves no process behind; its runs resume on the next command.
- A run that fails because the disk is full stops the grid: every other run would hit the same wall.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import dataclasses
import multiprocessing
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable

from harness.record import results
from harness.record.identity import RunSpec
from harness.record.results import disk_full
from harness.record.threads import configure_process
from harness.running import dask_cluster
from harness.running.dask_cluster import DaskUnavailable, check_address  # noqa: F401 - the CLI's names for them
from harness.running.plan import Entry, Plan, machine_cores, spec_seconds
from harness.running.progress import Progress
from harness.running.stopping import STALL_TIMEOUT, DiskFull
from harness.running.supervision import Supervisor, failure


def _die_with_parent(parent: int) -> None:
    """A worker must not outlive its driver: orphaned, it would take the next run off a queue that no
    one reads and block forever. Linux delivers SIGKILL when the parent dies; the watchdog thread
    covers other systems and the moment before prctl took effect."""
    if sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            import ctypes

            pr_set_pdeathsig = 1
            ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, signal.SIGKILL, 0, 0, 0)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(1)

    if os.getppid() != parent:
        os._exit(1)
    threading.Thread(target=watch, name="parent-watchdog", daemon=True).start()


def _worker_init(threads: int, parent: int | None = None) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    configure_process(threads)
    if parent is not None:
        _die_with_parent(parent)


class UnsafeRunDir(ValueError):
    """A run directory reached through a symbolic link (or holding one): nothing is run or written
    (CLI: one line, exit 2)."""


def run_serial(entries: list[Entry], progress: Progress, options: dict[str, Any] | None = None) -> None:
    from harness.running.runner import execute_run

    for entry in entries:
        try:
            summary = execute_run(
                entry.to_dict(),
                in_worker=False,
                **(options or {}),
                echo_note=lambda text, run=entry.name: progress.note(run, text),
            )
        except Exception as e:  # noqa: BLE001 - one run's OS error (EACCES, EIO, ...) fails that run only
            error = f"{type(e).__name__}: {e}"
            with contextlib.suppress(OSError):
                results.write_status(entry.run_dir, "failed", error=error)
            summary = {"run": entry.name, "state": "failed", "error": error, "disk_full": disk_full(e)}
        progress.record(summary)
        if summary.get("disk_full"):
            raise DiskFull(summary["error"])


def run_pool(
    entries: list[Entry],
    out: Path,
    workers: int,
    threads: int,
    progress: Progress,
    options: dict[str, Any] | None = None,
    stall_timeout: float | None = None,
) -> None:
    """Run the plan's entries on a spawned process pool of `workers`, round after round: a round ends when
    its runs are done or a worker died hard, which breaks the pool; the runs it lost are
    resubmitted on a fresh pool (a Dask cluster's runs go through `harness.running.dask_cluster.run`)."""
    timeout = STALL_TIMEOUT if stall_timeout is None else stall_timeout
    Supervisor(_Pool(list(entries), workers, threads, progress, options or {}), progress, timeout).run()


class _Pool:
    """The process pool as a supervised backend (`harness.running.supervision.Backend`): rounds of
    runs on a fresh pool each, a round ending when its runs are done or a hard crash broke it."""

    def __init__(self, entries: list[Entry], workers: int, threads: int, progress: Progress, options: dict[str, Any]) -> None:
        self.queue, self.workers, self.threads, self.progress, self.options = entries, workers, threads, progress, options
        self.crashes: dict[str, int] = {}
        self.stalled: set[str] = set()
        self.futures: dict[cf.Future, Entry] = {}
        self.lost: list[Entry] = []
        self.pool: cf.Executor | None = None

    def new_pool(self) -> cf.Executor:
        return cf.ProcessPoolExecutor(
            self.workers,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=_worker_init,
            initargs=(self.threads, os.getpid()),
        )

    def begin(self) -> None:
        if self.queue:
            self.next_round()

    def next_round(self) -> None:
        """The queued runs on a fresh pool. A run that was in flight when a worker died is a
        suspect; it reruns alone, so that a second death is its own and an innocent run beside
        the culprit is not failed with it."""
        from harness.running.runner import execute_run

        suspects = [s for s in self.queue if self.crashes.get(s.name)]
        batch = suspects[:1] or self.queue
        self.queue = [s for s in self.queue if s not in batch]
        # Which runs began on this pool: a start writes a new `started` into the run's status. Judged
        # by that change, and stalls timed on the driver's monotonic clock, so that a jump of the
        # wall clock neither kills healthy runs nor hides a hung one.
        self.started_before = {s.name: (results.read_status(s.run_dir) or {}).get("started") for s in batch}
        self.stopped_by_us = False  # a stalled run's worker, killed here: not a crash of the others'
        self.pool = self.new_pool()
        self.futures = {self.pool.submit(execute_run, s.to_dict(), True, **self.options): s for s in batch}

    def pending(self) -> bool:
        return bool(self.futures or self.queue)

    def poll(self, seconds: float) -> list[dict[str, Any]]:
        done, _ = cf.wait(set(self.futures), timeout=seconds, return_when=cf.FIRST_COMPLETED)
        settled = []
        for f in done:
            spec = self.futures.pop(f)
            if spec.name in self.stalled:  # reported when it stalled
                continue
            summary = self.collect(f, spec)
            if summary is not None:
                settled.append(summary)
        if not self.futures:  # the round is over: its lost runs go round again on a fresh pool
            self.pool.shutdown(wait=True, cancel_futures=True)
            retry, failed = self.after_crash(self.lost)
            self.lost, self.queue = [], retry + self.queue
            settled += failed
            if self.queue:
                self.next_round()
        return settled

    def collect(self, f: cf.Future, spec: Entry) -> dict[str, Any] | None:
        """A finished future's summary, or None for a run lost with the broken pool."""
        try:
            return f.result()
        except cf.process.BrokenProcessPool:
            self.lost.append(spec)
            return None
        except Exception as e:  # noqa: BLE001 - e.g. a result that did not unpickle
            error = "no space left on device" if disk_full(e) else f"{type(e).__name__}: {e}"
            return failure(spec.run_dir, spec.name, error, disk_full(e))

    def in_flight(self) -> list[Entry]:
        return [e for f, e in self.futures.items() if not f.done()]

    def running(self) -> int:
        # A pool queues one call ahead, so futures "running" can exceed its workers.
        return min(sum(1 for f in self.futures if f.running()), self.workers)

    def began(self, entry: Entry, status: dict[str, Any]) -> bool:
        return status.get("started") != self.started_before.get(entry.name)

    def leave(self, entry: Entry, status: dict[str, Any]) -> str | None:
        """A stalled run's worker is killed (SIGKILL also ends a stopped one), which breaks the
        pool: the other runs in flight are resubmitted (they resume from their checkpoints)."""
        processes = getattr(self.pool, "_processes", None) or {}
        pid = status.get("pid")
        if pid not in processes:
            return None  # not one of our workers: never signalled
        with contextlib.suppress(OSError):
            os.kill(pid, signal.SIGKILL)
            processes[pid].join(5)
        self.stalled.add(entry.name)
        self.stopped_by_us = True
        for f in [f for f, s in self.futures.items() if s is entry]:
            f.cancel()
        return "its worker was stopped"

    def stop(self) -> tuple[list[Path], bool]:
        """Stop the workers; their runs are marked interrupted."""
        # Before stopping: once its workers are gone the pool marks every future done (broken).
        in_flight = [spec.run_dir for f, spec in self.futures.items() if not f.done()]
        if self.pool is not None:
            _stop(self.pool)
        return in_flight, False

    def close(self) -> None:
        pass

    def after_crash(self, lost: list[Entry]) -> tuple[list[Entry], list[dict[str, Any]]]:
        """After a hard crash every run in flight was lost; only those that had started are
        suspects (the others were merely pending). A suspect that dies twice is failed. The runs
        to run again, and the summaries of those failed."""
        retry, failed = [], []
        for spec in (s for s in lost if s.name not in self.stalled):
            status = results.read_status(spec.run_dir)
            if self.stopped_by_us or not status or status.get("state") != results.State.RUNNING or not self.began(spec, status):
                retry.append(spec)
                continue
            self.crashes[spec.name] = self.crashes.get(spec.name, 0) + 1
            if self.crashes[spec.name] >= 2:
                error = "worker process died hard (segfault, os._exit or kill) twice while running this run"
                failed.append(failure(spec.run_dir, spec.name, error))
            else:
                retry.append(spec)
        if retry:
            self.progress.say(f"a worker died; rebuilding the pool for {len(retry)} run(s)")
        return retry, failed


def _stop(pool: cf.Executor) -> None:
    processes = list((getattr(pool, "_processes", None) or {}).values())  # the pool has no public kill
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in processes:
        proc.terminate()
    deadline = time.monotonic() + 5
    for proc in processes:  # none may outlive the driver, which is about to exit
        proc.join(max(deadline - time.monotonic(), 0.1))
        if proc.is_alive():
            proc.kill()
            proc.join(1)


@dataclasses.dataclass(frozen=True)
class Execution:
    """How a plan is executed: the options of `harness run`, `harness figure` and `api.run` that
    leave the results alone. `stall_timeout`: seconds without progress after which a run is
    reported stalled and the grid goes on without it (None: STALL_TIMEOUT; the serial executor
    does not watch); `tensorboard`: each run also writes TensorBoard scalars; `keep_checkpoint`:
    each finished run keeps its whole final checkpoint, so that a larger budget grows it (its
    agent.pt is kept always); `wandb`: each run also logs its scalars to Weights & Biases, grouped
    by its results folder."""

    workers: int = 1
    backend: str = "process"  # process | serial | dask
    address: str | None = None
    dashboard: str | None = None
    tensorboard: bool = False
    keep_checkpoint: bool = True
    stall_timeout: float | None = None
    force: bool = False
    cluster: dask_cluster.ClusterOptions | None = None  # attempts, TLS, Slurm (dask and slurm executors)
    wandb: bool = False

    def local_cores(self) -> int | None:
        """The cores its runs share, where they run on this machine (the process pool, serially, a
        local Dask cluster); None where they run elsewhere (a scheduler's workers, Slurm jobs)."""
        if self.backend == "serial":
            return 1
        if self.backend == "slurm" or self.address is not None:
            return None
        return machine_cores()

    def problem(self) -> str | None:
        """What is wrong with these options (one line), or None."""
        if isinstance(self.workers, bool) or not isinstance(self.workers, int) or self.workers <= 0:
            return f"--workers must be positive, got {self.workers!r}"
        if self.backend not in BACKENDS:
            return f"--executor {self.backend!r} is not valid; accepted: {', '.join(BACKENDS)}"
        if self.stall_timeout is not None and not 0 < self.stall_timeout < float("inf"):
            return f"--stall-timeout must be a positive, finite duration, got {self.stall_timeout!r}"
        if self.tensorboard:
            from harness.running.tensorboard import missing

            if missing():
                return missing()
        if self.wandb:
            from harness.running import wandb_log

            if wandb_log.missing():
                return wandb_log.missing()
        if self.address and self.backend not in dask_cluster.BACKENDS:
            return "--address needs --executor dask"
        if self.dashboard and (self.backend != "dask" or self.address):
            return "--dashboard needs --executor dask without --address (a scheduler you start serves its own)"
        if self.dashboard and dashboard_problem(self.dashboard):
            return dashboard_problem(self.dashboard)
        if self.address and check_address(self.address):
            return check_address(self.address)
        if self.backend in dask_cluster.BACKENDS:
            try:
                import distributed  # noqa: F401
            except ImportError:
                return f"--executor {self.backend} needs the optional Dask extra: pip install -e '.[dask]'"
        return dask_cluster.check_options(self.backend, self.address, self.cluster or dask_cluster.ClusterOptions())


BACKENDS = ("process", "serial", *dask_cluster.BACKENDS)


def dashboard_problem(address: str) -> str | None:
    """Why `--dashboard` is not HOST:PORT with a port of 1-65535 (one line), or None."""
    host, sep, port = str(address).rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536 or any(c.isspace() or c == "/" for c in host):
        return f"--dashboard {address!r} is not HOST:PORT (e.g. 127.0.0.1:8787, a port of 1-65535)"
    return None


@dataclasses.dataclass(frozen=True)
class Outcome:
    """What executing a plan did: runs started, finished runs skipped, and the names of the runs
    that failed (or stalled) and of those left to another process running them."""

    ran: int
    skipped: int
    failed: list[str]
    busy: list[str]
    summaries: dict[str, dict[str, Any]]


class Conflict(ValueError):
    """Finished runs of other settings where the plan would write, and no --force."""


def execute(grid: Plan, how: Execution, echo: Callable[[str], None] = print) -> Outcome:
    """Execute the plan's runs as its entries say (new, resumed, set aside, extended; with `force`
    its conflicting ones too, the old runs kept aside by their workers), longest first. The front
    door has admitted the plan (`Plan.admission`): conflicts without `force` are not run here.

    Raises UnsafeRunDir, before anything is written, when a run to run is reached through a
    symbolic link or holds one."""
    todo = _check(grid, how, echo)
    outs = {e.out for e in todo}
    if len(outs) > 1:
        raise ValueError(f"a plan executes in one output directory at a time, not {len(outs)}")
    out = outs.pop() if outs else None
    threads = max((e.spec.threads for e in todo), default=1)
    # Connect to Dask before anything is renamed or written: a wrong --address changes nothing.
    # A local cluster starts no more worker processes than there are runs to run.
    cluster = (
        dask_cluster.connect(
            how.backend, min(how.workers, len(todo)), threads, how.address, how.dashboard, how.cluster, len(todo)
        )
        if how.backend in dask_cluster.BACKENDS and todo
        else None
    )
    close = cluster.close if cluster else lambda: None
    options = {"tensorboard": how.tensorboard, "keep_checkpoint": how.keep_checkpoint}
    if how.wandb:  # the grid: its results folder
        options["wandb_group"] = Path(out or ".").resolve().name
    progress = None
    try:
        entries = sorted(todo, key=lambda e: spec_seconds(e.spec), reverse=True)  # longest runs first
        if grid.finished:
            echo(f"skipping {len(grid.finished)} finished run(s)")
        if entries:
            echo(f"running {len(entries)} run(s) on {_where(how, cluster)}")
        est = grid.estimate(how.workers, how.local_cores(), how.force)
        progress = Progress([e.spec for e in entries], out or Path("."), echo, expected=est.hours * 3600 if est else None)
        if entries:
            if how.backend == "serial":
                run_serial(entries, progress, options)
            elif cluster:
                dask_cluster.run(cluster, entries, out, progress, options, how.stall_timeout)
            else:
                run_pool(entries, out, how.workers, threads, progress, options=options, stall_timeout=how.stall_timeout)
            progress.tick(0, force=True)
    finally:
        if progress is not None:
            progress.close()
        close()
    done = progress.finished
    failed = [r for r, s in done.items() if s["state"] not in (results.State.FINISHED, results.State.BUSY)]
    busy = [r for r, s in done.items() if s["state"] == results.State.BUSY]
    return Outcome(len(entries), len(grid.finished), failed, busy, dict(done))


def _check(grid: Plan, how: Execution, echo: Callable[[str], None]) -> list[Entry]:
    """The plan's runs to run, once nothing stands in their way (options, links); damaged finished
    runs said as `harness status` says them."""
    problem = how.problem()
    if problem:
        raise ValueError(problem)
    todo = grid.to_run(how.force)
    for entry in todo:
        unsafe = results.unsafe_run_path(entry.out, entry.name)
        if unsafe:
            raise UnsafeRunDir(
                f"{unsafe}: a run directory must not lead outside {entry.out}; nothing was run or "
                "written (remove the link, or use another --out)"
            )
    for entry in grid.finished:
        if entry.problem:
            echo(f"warning: finished run {entry.name}: {entry.problem}")
    return todo


def _where(how: Execution, cluster) -> str:
    """Where a grid runs, as its first line says: its workers, or the cluster it was sent to."""
    if cluster is None or how.backend == "dask" and how.address is None:
        return f"{how.workers if how.backend != 'serial' else 1} worker(s)"
    return cluster.where


def run_grid(specs: list[RunSpec], out: Path, echo: Callable[[str], None] = print, **how: Any) -> Outcome:
    """Plan, admit and execute a list of specs in `out` in one call (scripts, benchmarks and
    tests); `how`: the fields of Execution. Raises Conflict where a front door would refuse."""
    grid, execution = Plan.of(specs, Path(out)), Execution(**how)
    refusal = grid.admission(execution, yes=True).refusal
    if refusal:
        raise Conflict(refusal)
    return execute(grid, execution, echo)
