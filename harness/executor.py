"""Run a grid: skip what is done, run the rest on a process pool (or serially), survive crashes.

- A finished run with the same result hash is skipped; failed, interrupted or unfinished runs are
  redone; a finished run whose hash differs is never overwritten without `force` (and then its
  directory is kept beside the new one as `seed<N>.replaced-<time>`).
- Workers are spawned (forking after torch has run can hang), limited to `threads` threads, ignore
  SIGINT, and receive plain data for the module-level `runner.execute_run`.
- One hard crash (segfault, os._exit, kill -9) breaks the whole pool: the runs in flight are
  resubmitted on a fresh pool, runs that were in flight one at a time; one that crashes again alone is failed.
- Ctrl-C (or SIGTERM) cancels pending runs, stops the workers and marks their runs interrupted.
- Workers die with the driver (Linux: a parent-death signal; elsewhere a watchdog thread), so a
  driver killed with kill -9 leaves no process behind; its runs resume on the next command.
- A run that fails because the disk is full stops the grid: every other run would hit the same wall.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import multiprocessing
import os
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable

from harness import dask_cluster, results
from harness.dask_cluster import DaskUnavailable, check_address  # noqa: F401 - the CLI's names for them
from harness.grid import RunSpec, spec_seconds
from harness.runner import disk_full


class Terminated(KeyboardInterrupt):
    """SIGTERM, handled as Ctrl-C (runs marked interrupted, workers stopped)."""


class DiskFull(OSError):
    """A run failed with ENOSPC: the driver stops the grid instead of failing run after run."""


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
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ[var] = str(threads)
    if parent is not None:
        _die_with_parent(parent)


def plan(specs: list[RunSpec], out: Path) -> tuple[list[RunSpec], list[RunSpec], list[tuple[RunSpec, str]]]:
    """Split the grid into (to run, finished and skipped, finished with a different hash)."""
    todo, done, conflicts = [], [], []
    for spec in specs:
        status = results.read_status(out / spec.run_name)
        if status and status.get("state") == "finished":
            if status.get("hash") == spec.result_hash():
                done.append(spec)
            else:
                conflicts.append((spec, status.get("hash", "?")))
        else:
            todo.append(spec)
    return todo, done, conflicts


def samples_done(spec: RunSpec, out: Path) -> int:
    """Samples an unfinished run of these very settings has behind it: its checkpoint resumes there."""
    run_dir = out / spec.run_name
    status = results.read_status(run_dir)
    if not status or status.get("hash") != spec.result_hash() or not (run_dir / results.CHECKPOINT).exists():
        return 0
    return max(status.get("checkpoint_steps") or 0, 0)


def begun_with_other_settings(spec: RunSpec, out: Path) -> bool:
    """An unfinished run in this run's directory with another result hash (kept aside when it starts)."""
    status = results.read_status(out / spec.run_name)
    return bool(status) and status.get("state") != "finished" and status.get("hash") not in (None, spec.result_hash())


def set_aside(run_dir: Path) -> Path:
    """Keep a finished run that --force replaces: rename it (`seed<N>.replaced-<time>`, with a
    number after it where something already has that name), never delete it."""
    return results.set_aside(run_dir, "replaced")


# Seconds a run may go without progress (no status update, no heartbeat: see runner._Heartbeat)
# before it is reported stalled and its worker stopped. The longest legitimate pause is one SLBO
# inner iteration or one evaluation: seconds to minutes on this machine, well under this.
STALL_TIMEOUT = 1800.0


class UnsafeRunDir(ValueError):
    """A run directory reached through a symbolic link (or holding one): nothing is run or written
    (CLI: one line, exit 2)."""


class Progress:
    """Runs done / running / failed, samples/s and ETA, read from the runs' status files.

    On a terminal (`live`, default: stderr is one) a single tqdm line redrawn every second, the
    run messages printed above it; otherwise (a log file) one line every `every` seconds (60)."""

    def __init__(self, specs: list[RunSpec], out: Path, echo: Callable[[str], None], every: float | None = None,
                 live: bool | None = None):
        self.specs, self.out, self.echo = specs, out, echo
        self.live = sys.stderr.isatty() if live is None else live
        self.every = every if every is not None else (1.0 if self.live else 60.0)
        self.total = sum(s.budget for s in specs)
        self.start = time.time()
        self.last = self.start
        self.finished: dict[str, dict[str, Any]] = {}
        self.said: dict[str, int] = {}  # notes said per run, as they happened
        # samples of resumed runs at the start: not counted in samples/s
        self.at_start = {s.run_name: self._status_steps(s) for s in specs}
        self.initial = sum(self.at_start.values())
        self.bar = None
        if self.live and specs:
            from tqdm import tqdm

            self.bar = tqdm(total=self.total, initial=self.initial, unit="sample", unit_scale=True,
                            dynamic_ncols=True, file=sys.stderr, smoothing=0.05, mininterval=self.every)

    def say(self, text: str) -> None:
        if self.bar is None:
            self.echo(text)
        else:
            with self.bar.external_write_mode():
                self.echo(text)

    def note(self, run: str, text: str) -> None:
        """A run's note, said once, when it happens."""
        self.said[run] = self.said.get(run, 0) + 1
        self.say(f"note: {run}: {text}")

    def poll_notes(self, specs: list[RunSpec]) -> None:
        """Say the new notes that running runs of this grid keep in their status.json."""
        for spec in specs:
            status = results.read_status(self.out / spec.run_name)
            if not status or status.get("state") != "running" or status.get("started", 0) < self.start:
                continue  # not begun by this grid: its notes are an older run's
            for text in (status.get("notes") or [])[self.said.get(spec.run_name, 0):]:
                self.note(spec.run_name, str(text))

    def record(self, summary: dict[str, Any]) -> None:
        self.finished[summary["run"]] = summary
        for note in (summary.get("notes") or [])[self.said.get(summary["run"], 0):]:
            self.note(summary["run"], note)
        if summary["state"] == "finished" and summary.get("already"):
            self.say(f"finished {summary['run']} (by another process)")
        elif summary["state"] == "finished":
            self.say(f"finished {summary['run']}: return {summary['last_return']:.1f} "
                      f"in {summary['wall_time']:.0f}s")
        elif summary["state"] == "busy":
            self.say(f"skipped {summary['run']}: running in another process")
        else:
            self.say(f"{summary['state']} {summary['run']}: {summary.get('error')}")

    def _status_steps(self, spec: RunSpec) -> int:
        return (results.read_status(self.out / spec.run_name) or {}).get("steps", 0) or 0

    def _elsewhere(self, spec: RunSpec) -> bool:
        """Finished or being run by another process: its samples are not this grid's work."""
        done = self.finished.get(spec.run_name)
        return bool(done) and (done["state"] == "busy" or bool(done.get("already")))

    def _steps(self, ours: bool = False) -> int:
        steps = 0
        for s in self.specs:
            if ours and self._elsewhere(s):
                continue
            done = self.finished.get(s.run_name)
            if done and done["state"] == "finished":
                steps += s.budget
            elif not done:
                steps += self._status_steps(s)
            else:  # failed, or busy elsewhere: what it had when this grid began
                steps += self.at_start[s.run_name]
        return steps

    def tick(self, running: int, force: bool = False) -> None:
        now = time.time()
        if not force and now - self.last < self.every:
            return
        self.last = now
        steps = self._steps()
        failed = sum(d["state"] not in ("finished", "busy") for d in self.finished.values())
        ok = len(self.finished) - failed
        counts = f"{ok}/{len(self.specs)} done, {running} running, {failed} failed"
        if self.bar is not None:
            self.bar.set_postfix_str(counts, refresh=False)
            self.bar.update(max(steps, self.initial) - self.bar.n)
            return
        # the rate and the ETA count only the samples this grid makes itself
        made = self._steps(ours=True) - sum(self.at_start[s.run_name] for s in self.specs if not self._elsewhere(s))
        rate = made / max(now - self.start, 1e-9)
        left = sum(s.budget - self._status_steps(s) for s in self.specs if s.run_name not in self.finished)
        eta = left / rate if rate > 0 else float("inf")
        eta_text = f"{eta / 60:.1f} min" if eta != float("inf") else "?"
        self.echo(f"[{counts}] {rate:,.0f} samples/s, ETA {eta_text}")

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def run_serial(specs: list[RunSpec], out: Path, progress: Progress, options: dict[str, Any] | None = None) -> None:
    from harness.runner import execute_run

    for spec in specs:
        try:
            summary = execute_run(spec.to_dict(), str(out), in_worker=False, **(options or {}),
                                  echo_note=lambda text, run=spec.run_name: progress.note(run, text))
        except Exception as e:  # noqa: BLE001 - one run's OS error (EACCES, EIO, ...) fails that run only
            error = f"{type(e).__name__}: {e}"
            with contextlib.suppress(OSError):
                results.write_status(out / spec.run_name, "failed", error=error)
            summary = {"run": spec.run_name, "state": "failed", "error": error, "disk_full": disk_full(e)}
        progress.record(summary)
        if summary.get("disk_full"):
            raise DiskFull(summary["error"])


def run_pool(specs: list[RunSpec], out: Path, workers: int, threads: int, progress: Progress,
             make_executor: Callable[[], cf.Executor] | None = None, options: dict[str, Any] | None = None,
             stall_timeout: float | None = None) -> None:
    from harness.runner import execute_run

    def new_pool() -> cf.Executor:
        if make_executor:
            return make_executor()
        return cf.ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"),
                                      initializer=_worker_init, initargs=(threads, os.getpid()))

    pending = list(specs)
    crashes: dict[str, int] = {}
    stalled: set[str] = set()
    timeout = STALL_TIMEOUT if stall_timeout is None else stall_timeout
    while pending:
        pool_started = time.time()
        stopped_by_us = False  # a stalled run's worker, killed here: not a crash of the others'
        last_check = pool_started
        pool = new_pool()
        # A run that was in flight when a worker died is a suspect; it reruns alone, so that a
        # second death is its own and an innocent run beside the culprit is not failed with it.
        suspects = [s for s in pending if crashes.get(s.run_name)]
        batch = suspects[:1] or pending
        deferred = [s for s in pending if s not in batch]
        futures = {pool.submit(execute_run, s.to_dict(), str(out), True, **(options or {})): s for s in batch}
        pending = []
        try:
            not_done = set(futures)
            while not_done:
                done, not_done = cf.wait(not_done, timeout=1.0, return_when=cf.FIRST_COMPLETED)
                for f in done:
                    spec = futures.pop(f)  # dropped at once: Dask recomputes results still referenced
                    if spec.run_name in stalled:
                        continue  # reported when it stalled
                    try:
                        summary = f.result()
                    except cf.process.BrokenProcessPool:
                        pending.append(spec)
                        continue
                    except Exception as e:  # noqa: BLE001 - e.g. a result that did not unpickle
                        error = "no space left on device" if disk_full(e) else f"{type(e).__name__}: {e}"
                        with contextlib.suppress(OSError):  # the disk may be full
                            results.write_status(out / spec.run_name, "failed", error=error)
                        summary = {"run": spec.run_name, "state": "failed", "error": error, "disk_full": disk_full(e)}
                    progress.record(summary)
                    if summary.get("disk_full"):
                        raise DiskFull(summary["error"])
                in_flight = [futures[f] for f in not_done if f in futures]
                progress.poll_notes(in_flight)
                if time.time() - last_check >= min(5.0, timeout / 4):
                    last_check = time.time()
                    for spec in _stalled(in_flight, out, pool, pool_started, timeout, make_executor is not None):
                        stalled.add(spec.run_name)
                        stopped_by_us = stopped_by_us or not make_executor
                        for f in [f for f, s in futures.items() if s is spec]:
                            f.cancel()  # on Dask the worker is the cluster's: it is left to it
                            if make_executor:
                                not_done.discard(f)
                                futures.pop(f)
                        error = (f"stalled: no progress for {timeout:.0f}s (--stall-timeout); "
                                 + ("its worker was stopped" if not make_executor else "left to the Dask cluster")
                                 + "; rerun the same command to resume it from its checkpoint")
                        with contextlib.suppress(OSError):
                            results.write_status(out / spec.run_name, "stalled", error=error)
                        progress.record({"run": spec.run_name, "state": "stalled", "error": error})
                # A pool queues one call ahead, so futures "running" can exceed its workers.
                running = min(sum(1 for f in not_done if f.running()), workers)
                progress.tick(running)
        except (KeyboardInterrupt, DiskFull) as e:
            # Before stopping: once its workers are gone the pool marks every future done (broken).
            in_flight = [spec for f, spec in futures.items() if not f.done()]
            if make_executor:  # a cluster's executor: cancel our futures, its owner closes it
                for f in futures:
                    f.cancel()
            else:
                _stop(pool)
            why = ("stopped: the disk is full" if isinstance(e, DiskFull)
                   else f"interrupted ({'SIGTERM' if isinstance(e, Terminated) else 'Ctrl-C'})")
            for spec in in_flight:
                status = results.read_status(out / spec.run_name)
                if status and status.get("state") == "running":
                    with contextlib.suppress(OSError):  # a full disk may refuse this too
                        results.write_status(out / spec.run_name, "interrupted", error=why)
            raise
        if not make_executor:
            pool.shutdown(wait=True, cancel_futures=True)
        # After a hard crash, every run still in flight was lost; only those that had started
        # are suspects (the others were merely pending).
        retry = []
        for spec in (s for s in pending if s.run_name not in stalled):
            status = results.read_status(out / spec.run_name)
            if stopped_by_us or not status or status.get("state") != "running" or status.get("started", 0) < pool_started:
                retry.append(spec)
                continue
            crashes[spec.run_name] = crashes.get(spec.run_name, 0) + 1
            if crashes[spec.run_name] >= 2:
                error = "worker process died hard (segfault, os._exit or kill) twice while running this run"
                results.write_status(out / spec.run_name, "failed", error=error)
                progress.record({"run": spec.run_name, "state": "failed", "error": error})
            else:
                retry.append(spec)
        if retry:
            progress.say(f"a worker died; rebuilding the pool for {len(retry)} run(s)")
        pending = retry + deferred


def _stalled(in_flight: list[RunSpec], out: Path, pool: cf.Executor, pool_started: float, timeout: float,
             cluster: bool) -> list[RunSpec]:
    """The runs in flight that have made no progress for `timeout` seconds; on the process pool
    their workers are killed (SIGKILL also ends a stopped one), which breaks the pool: the other
    runs in flight are resubmitted (they resume from their checkpoints)."""
    found = []
    processes = getattr(pool, "_processes", None) or {}
    for spec in in_flight:
        run_dir = out / spec.run_name
        status = results.read_status(run_dir)
        if not status or status.get("state") != "running" or status.get("started", 0) < pool_started:
            continue  # not begun on this pool (queued ahead), or already done
        if time.time() - results.last_progress(run_dir, status) < timeout:
            continue
        pid = status.get("pid")
        if not cluster:
            if pid not in processes:
                continue  # not one of our workers: never signalled
            with contextlib.suppress(OSError):
                os.kill(pid, signal.SIGKILL)
                processes[pid].join(5)
        found.append(spec)
    return found


def _stop(pool: cf.Executor) -> None:
    processes = list((getattr(pool, "_processes", None) or {}).values())  # the pool has no public kill
    pool.shutdown(wait=False, cancel_futures=True)
    for proc in processes:
        proc.terminate()
    deadline = time.time() + 5
    for proc in processes:  # none may outlive the driver, which is about to exit
        proc.join(max(deadline - time.time(), 0.1))
        if proc.is_alive():
            proc.kill()
            proc.join(1)


def run_grid(specs: list[RunSpec], out: Path, workers: int = 1, threads: int = 1, backend: str = "process",
             force: bool = False, echo: Callable[[str], None] = print, address: str | None = None,
             dashboard: str | None = None, tensorboard: bool = False, keep_checkpoint: bool = False,
             stall_timeout: float | None = None, cluster: dask_cluster.ClusterOptions | None = None) -> dict[str, Any]:
    """`tensorboard`: each run also writes TensorBoard scalars in its directory; `keep_checkpoint`:
    each finished run keeps its whole final checkpoint (its agent.pt is kept always).
    `stall_timeout`: seconds without progress after which a run is reported stalled and the grid
    goes on without it (None: STALL_TIMEOUT; the serial executor does not watch).

    Raises UnsafeRunDir, before anything is written, when a run to run is reached through a
    symbolic link or holds one."""
    out = Path(out)
    options = {"tensorboard": tensorboard, "keep_checkpoint": keep_checkpoint}
    if stall_timeout is not None and not stall_timeout > 0:
        raise ValueError(f"stall_timeout must be positive seconds, got {stall_timeout}")
    for spec in specs:
        unsafe = results.unsafe_run_path(out, spec.run_name)
        if unsafe and spec not in plan([spec], out)[1]:  # a finished run is only read
            raise UnsafeRunDir(f"{unsafe}: a run directory must not lead outside {out}; nothing was run or "
                               "written (remove the link, or use another --out)")
    todo, done, conflicts = plan(specs, out)
    for spec in done:
        problem = results.eval_problem(out / spec.run_name, results.read_status(out / spec.run_name))
        if problem:
            echo(f"warning: finished run {spec.run_name}: {problem}; left as it is (compare, plot and collect "
                 "skip it; delete the run directory to redo it)")
    if conflicts and not force:
        raise FileExistsError(conflicts)
    # Connect to Dask before anything is renamed or written: a wrong --address changes nothing.
    # A local cluster starts no more worker processes than there are runs to run.
    runs = len(todo) + len(conflicts)
    pool = dask_cluster.connect(backend, min(workers, runs), threads, address, dashboard, cluster, runs) \
        if backend in dask_cluster.BACKENDS and runs else None
    close = pool.close if pool else lambda: None
    progress = None
    try:
        for spec, _ in conflicts:
            echo(f"--force: keeping the old {spec.run_name} as {set_aside(out / spec.run_name).name}")
        todo += [s for s, _ in conflicts]
        todo.sort(key=spec_seconds, reverse=True)  # longest runs first
        if done:
            echo(f"skipping {len(done)} finished run(s)")
        if todo:
            echo(f"running {len(todo)} run(s) on {workers if backend != 'serial' else 1} worker(s)")
        progress = Progress(todo, out, echo)
        if todo:
            if backend == "serial":
                run_serial(todo, out, progress, options)
            elif pool:
                dask_cluster.run(pool, todo, out, progress, options, stall_timeout)
            else:
                run_pool(todo, out, workers, threads, progress, options=options, stall_timeout=stall_timeout)
            progress.tick(0, force=True)
    finally:
        if progress is not None:
            progress.close()
        close()
    failed = [r for r, s in progress.finished.items() if s["state"] not in ("finished", "busy")]
    busy = [r for r, s in progress.finished.items() if s["state"] == "busy"]
    return {"ran": len(todo), "skipped": len(done), "failed": failed, "busy": busy}
