"""A grid on a Dask cluster: a local one, a scheduler started elsewhere (tcp:// or tls://), or Slurm jobs.

Dask does the distributing; this module makes a cluster as trustworthy as the process pool:

- Every run is `runner.execute_run` in a worker, its results written to the absolute --out (a
  worker's working directory is its own), with the Progress, status files and summaries of the pool.
- A worker that dies under a run (preemption, kill -9, a segfault, out of memory) costs that run an
  attempt: it is started again, on another worker where there is one, and resumes from its last
  checkpoint, up to `attempts` starts; the terminal says each time. Dask's own retry after a worker
  death (`distributed.scheduler.allowed-failures`) is 0 on the clusters started here; a scheduler
  started elsewhere keeps its own setting and restarts the run itself that many times, which the
  driver sees (each start is an event) and counts the same way; after them its KilledWorker is an
  attempt like any other, and the run is submitted again under a fresh key.
- A worker that leaves cleanly (retired, scaled down) hands its run back: the run is interrupted at
  once (status "interrupted"), and the restart Dask gives it elsewhere is not counted as an attempt.
- A driver that stops (Ctrl-C, SIGTERM, kill -9) releases its tasks; each worker then interrupts the
  run it was given, so that no run stays marked running that is not. A scheduler that is lost is
  said in one line (SchedulerLost) within SCHEDULER_GRACE seconds.
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import logging
import math
import os
import queue
import re
import socket
import ssl
import sys
import threading
import time
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from harness.record import results
from harness.record.identity import RunSpec
from harness.record.results import disk_full
from harness.record.threads import thread_variables
from harness.running.stopping import (
    STALL_TIMEOUT,
    SchedulerLost,  # noqa: F401 - the CLI's name for it
)
from harness.running.supervision import Supervisor, failure

BACKENDS = ("dask", "slurm")
# Starts a run gets before the deaths of its workers fail it: enough for a node preempted twice in a
# run; a run that kills every worker it is given (a segfault) is failed after as many.
DEFAULT_ATTEMPTS = 3
# Seconds without the scheduler before the driver gives up. Its workers close when they lose it (Dask
# has no reconnecting worker), so waiting longer saves nothing; a blip shorter than this is ridden out.
SCHEDULER_GRACE = 5.0
# Seconds a stopping driver waits for the runs it gave out to be interrupted by their workers.
HAND_BACK_WAIT = 20.0
# Seconds a run started again waits for its previous start (on a worker that is leaving) to let go.
LOCK_WAIT = 30.0
TOPIC = "slbo-bench-runs"  # the workers' events: a run began, a run was handed back


class DaskUnavailable(ValueError):
    """The Dask scheduler named by --address cannot be reached or refuses us (CLI: one line, exit 2)."""


ADDRESS = re.compile(r"(tcp|tls)://(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+):(\d{1,5})")


def check_address(address: str) -> str | None:
    """Why `address` is not a scheduler address, or None."""
    m = ADDRESS.fullmatch(address)
    if not m or not 0 < int(m.group(3)) < 65536:
        return f"--address {address!r} is not a Dask scheduler address; accepted: tcp://HOST:PORT or tls://HOST:PORT"
    return None


@dataclass
class ClusterOptions:
    """What the command line says about the cluster beyond --address; None: Dask's configuration."""

    attempts: int = DEFAULT_ATTEMPTS
    tls_ca_file: str | None = None
    tls_cert: str | None = None
    tls_key: str | None = None
    slurm_partition: str | None = None
    slurm_account: str | None = None
    slurm_walltime: str | None = None
    slurm_cores: int | None = None
    slurm_jobs: int | None = None


def check_options(backend: str, address: str | None, opts: ClusterOptions) -> str | None:
    """Why these cluster options cannot work (one line), or None; nothing is started."""
    if opts.attempts < 1:
        return f"--max-attempts must be at least 1, got {opts.attempts}"
    tls = [opts.tls_ca_file, opts.tls_cert, opts.tls_key]
    if any(tls) and not (address or "").startswith("tls://"):
        return "--tls-ca-file, --tls-cert and --tls-key need --executor dask --address tls://HOST:PORT"
    if any(tls) and not (opts.tls_ca_file and opts.tls_cert):
        return "--address tls:// needs --tls-ca-file and --tls-cert (and --tls-key unless the key is in the cert file)"
    for name, path in zip(("--tls-ca-file", "--tls-cert", "--tls-key"), tls):
        if path and not os.access(path, os.R_OK):
            return f"{name} {path}: not a readable file"
    slurm = [opts.slurm_partition, opts.slurm_account, opts.slurm_walltime, opts.slurm_cores, opts.slurm_jobs]
    if backend != "slurm" and any(v is not None for v in slurm):
        return "--slurm-* options need --executor slurm"
    if backend == "slurm":
        if address:
            return "--address needs --executor dask (--executor slurm starts its own scheduler)"
        for name, value in (("--slurm-cores", opts.slurm_cores), ("--slurm-jobs", opts.slurm_jobs)):
            if value is not None and value < 1:
                return f"{name} must be at least 1, got {value}"
        try:
            import dask_jobqueue  # noqa: F401
        except ImportError:
            return "--executor slurm needs the optional Dask extra (dask-jobqueue): pip install -e '.[dask]'"
    if address and address.startswith("tls://") and not any(tls):
        import dask

        if not (
            dask.config.get("distributed.comm.tls.ca-file", None) and dask.config.get("distributed.comm.tls.client.cert", None)
        ):
            return (
                "--address tls:// needs certificates: --tls-ca-file, --tls-cert, --tls-key, or Dask's configuration "
                "(distributed.comm.tls.ca-file, distributed.comm.tls.client.cert and .key)"
            )
    return None


def security(opts: ClusterOptions):
    """Mutual TLS with encryption required: from the options where given, else Dask's configuration
    (`distributed.comm.tls.*`, which Security() reads)."""
    from distributed.security import Security

    if opts.tls_ca_file:
        return Security(
            tls_ca_file=opts.tls_ca_file, tls_client_cert=opts.tls_cert, tls_client_key=opts.tls_key, require_encryption=True
        )
    return Security()


def _probe(address: str, sec) -> None:
    """A plain connect (and, for tls://, a handshake) first: Dask retries a refused or failed
    connection for its whole timeout and then prints pages."""
    m = ADDRESS.fullmatch(address)
    host, port = m.group(2).strip("[]"), int(m.group(3))
    try:
        conn = socket.create_connection((host, port), timeout=5)
    except OSError as e:
        raise DaskUnavailable(f"cannot reach the Dask scheduler at {address}: {e.strerror or e}") from None
    with conn:
        if m.group(1) != "tls":
            return
        try:
            context = sec.get_connection_args("client")["ssl_context"]
            with context.wrap_socket(conn) as tls:
                tls.settimeout(1.0)  # TLS 1.3: a server refusing our certificate says so after the handshake
                with contextlib.suppress(TimeoutError, socket.timeout):
                    tls.recv(1)
        except (ssl.SSLError, OSError) as e:
            reason = getattr(e, "reason", None) or str(e).splitlines()[0]
            raise DaskUnavailable(
                f"the Dask scheduler at {address} refused the TLS connection ({reason}); "
                "check --tls-ca-file/--tls-cert/--tls-key or distributed.comm.tls.*"
            ) from None


def _quiet_dask() -> None:
    """The driver says what happened in its own lines; Dask's client (and the scheduler of a cluster
    started here) log the same as pages."""
    for name in (
        "distributed.client",
        "distributed.comm",
        "distributed.core",
        "distributed.batched",
        "distributed.deploy",
        "distributed.scheduler",
        "tornado",
    ):
        logging.getLogger(name).setLevel(logging.CRITICAL)


def _own_cluster_config():
    """What the clusters started here configure for their scheduler: a worker's death comes to the
    driver at once (it counts the attempts), and a single-threaded worker is given one run at a
    time, so that a worker that dies takes no queued run down with it."""
    import dask

    return dask.config.set({"distributed.scheduler.allowed-failures": 0, "distributed.scheduler.worker-saturation": 1.0})


class Cluster:
    """A connected client, what it is connected to, and how to let go of it."""

    def __init__(self, client, close: Callable[[], None], where: str) -> None:
        self.client, self._close, self.where = client, close, where
        self.attempts = DEFAULT_ATTEMPTS

    def close(self) -> None:
        with contextlib.suppress(Exception):  # a lost scheduler: nothing left to close cleanly
            self._close()


def local_cluster(workers: int, threads: int, dashboard: str | None = None) -> Cluster:
    """`workers` single-threaded worker processes bound to 127.0.0.1, with Dask's dashboard only
    when `dashboard` (HOST:PORT) asks for one."""
    import dask
    from distributed import Client, LocalCluster

    env = thread_variables(threads)
    with _own_cluster_config():
        if dashboard:
            cluster = LocalCluster(
                n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=dashboard, env=env
            )
        else:
            # Dask's scheduler starts an HTTP server (on 8787) even without a dashboard: give it no
            # routes and a throw-away loopback port, then close it, so that nothing listens for HTTP.
            with dask.config.set({"distributed.scheduler.http.routes": []}):
                cluster = LocalCluster(
                    n_workers=workers,
                    threads_per_worker=1,
                    processes=True,
                    host="127.0.0.1",
                    dashboard_address=None,
                    env=env,
                    scheduler_kwargs={"dashboard": False, "dashboard_address": "127.0.0.1:0"},
                )
            http = getattr(cluster.scheduler, "http_server", None)
            if http is not None:
                http.stop()
    client = Client(cluster)

    def close() -> None:
        client.close()
        cluster.close()

    return Cluster(client, close, "a local Dask cluster")


def remote_cluster(address: str, opts: ClusterOptions) -> Cluster:
    """A client of a scheduler started elsewhere, which keeps its own configuration."""
    from distributed import Client

    sec = security(opts) if address.startswith("tls://") else None
    _probe(address, sec)
    try:
        client = Client(address, timeout=15, security=sec)
    except (OSError, TimeoutError, ValueError, TypeError) as e:
        raise DaskUnavailable(f"cannot connect to the Dask scheduler at {address}: {str(e).splitlines()[0]}") from None
    return Cluster(client, client.close, f"the Dask scheduler at {address}")


def slurm_cluster(threads: int, opts: ClusterOptions):
    """A dask-jobqueue SLURMCluster (not yet scaled): each job `cores` single-threaded workers on the
    driver's Python, their BLAS and torch threads set in the job script. Options not given come from
    Dask's jobqueue configuration (jobqueue.slurm.*: queue, account, walltime, cores, memory, ...)."""
    import dask
    from dask_jobqueue import SLURMCluster

    conf = "jobqueue.slurm."
    cores = opts.slurm_cores or dask.config.get(conf + "cores", None) or 1
    prologue = [f"export {v}={n}" for v, n in thread_variables(threads).items()]
    prologue += [f"export {v}={os.environ[v]!r}" for v in ("HARNESS_PLUGINS", "PYTHONPATH") if os.environ.get(v)]
    kwargs: dict[str, Any] = {
        "cores": cores,
        "processes": cores,  # one thread per worker: a worker runs one run at a time
        "memory": dask.config.get(conf + "memory", None) or f"{4 * cores}GB",
        "python": sys.executable,
        "job_script_prologue": list(dask.config.get(conf + "job-script-prologue", None) or []) + prologue,
    }
    for key, value in (("queue", opts.slurm_partition), ("account", opts.slurm_account), ("walltime", opts.slurm_walltime)):
        if value is not None:
            kwargs[key] = value
    with _own_cluster_config():
        return SLURMCluster(**kwargs)


def connect(
    backend: str, workers: int, threads: int, address: str | None, dashboard: str | None, opts: ClusterOptions | None, runs: int
) -> Cluster:
    """The cluster the grid's `runs` runs go to; raises DaskUnavailable with one line."""
    opts = opts or ClusterOptions()
    _quiet_dask()
    cluster = _connect(backend, workers, threads, address, dashboard, opts, runs)
    cluster.attempts = opts.attempts
    return cluster


def _connect(
    backend: str, workers: int, threads: int, address: str | None, dashboard: str | None, opts: ClusterOptions, runs: int
) -> Cluster:
    if backend == "slurm":
        from distributed import Client

        cluster = slurm_cluster(threads, opts)
        # no more jobs than the runs fill; adapt, not scale: a job that ends (walltime, scancel,
        # preemption) is replaced while runs wait, and one left idle is let go
        jobs = min(opts.slurm_jobs or runs, math.ceil(runs / cluster._dummy_job.worker_processes))
        cluster.adapt(minimum_jobs=0, maximum_jobs=jobs)
        client = Client(cluster)

        def close() -> None:
            client.close()
            cluster.close()

        return Cluster(client, close, f"Slurm jobs (up to {jobs})")
    if address:
        return remote_cluster(address, opts)
    return local_cluster(workers, threads, dashboard)


# --- on the worker -----------------------------------------------------------------------------


_reasons: dict[int, str] = {}  # thread id -> why its run is being handed back


class HandedBack(KeyboardInterrupt):
    """Raised in the thread of a run whose task was released (the driver left) or whose worker is
    leaving: the runner records the run interrupted (its checkpoint intact) and lets go of it."""

    def __str__(self) -> str:
        return _reasons.get(threading.get_ident(), "handed back")


LEAVING = {"closing", "closing_gracefully", "closed", "failed"}


def _say_start(worker, key: str, run_dir: Path) -> None:
    """Tell the driver this run starts here, and what the last start left: "interrupted" by a
    hand-back, or still "running" after a death (its checkpoint then says where it resumes)."""
    # A start after a worker left: that worker's thread interrupts its run within a second or two.
    deadline = time.monotonic() + LOCK_WAIT
    while results.is_locked(run_dir) and time.monotonic() < deadline:
        time.sleep(0.25)
    before = results.read_status(run_dir) or {}
    handed_back = before.get("state") == "interrupted" and str(before.get("error")).startswith(HandedBack.__name__)
    event = {
        "key": key,
        "event": "start",
        "pid": os.getpid(),
        "worker": worker.address,
        "after_hand_back": handed_back,
        "checkpoint": before.get("checkpoint_steps") or 0,
    }
    worker.log_event(TOPIC, event)


def run_on_worker(entry_dict: dict[str, Any], options: dict[str, Any]) -> dict[str, Any]:
    """One run in a Dask worker, handed back as soon as it is no longer wanted there."""
    from distributed import get_worker

    from harness.running.runner import execute_run

    worker = get_worker()
    key = worker.get_current_task()
    name = RunSpec.from_dict(entry_dict["spec"]).run_name
    _say_start(worker, key, Path(entry_dict["out"]) / name)
    thread, guard, stop, done = threading.get_ident(), threading.Lock(), threading.Event(), [False]

    def watch() -> None:
        while not stop.wait(0.5):
            ts = worker.state.tasks.get(key)
            status = getattr(worker.status, "name", str(worker.status))
            why = (
                "its Dask task was cancelled (its driver stopped, or lost the scheduler)"
                if ts is None or ts.state in ("cancelled", "released", "forgotten")
                else f"its worker is leaving the cluster ({status}); it resumes elsewhere"
                if status in LEAVING
                else None
            )
            if why:
                with guard:
                    if not done[0]:
                        _reasons[thread] = why
                        with contextlib.suppress(Exception):
                            worker.log_event(TOPIC, {"key": key, "event": "handback"})
                        ctypes.pythonapi.PyThreadState_SetAsyncExc(ctypes.c_ulong(thread), ctypes.py_object(HandedBack))
                return

    watcher = threading.Thread(target=watch, name="run-handback", daemon=True)
    watcher.start()
    try:
        try:
            summary = execute_run(entry_dict, True, **options)
        finally:
            with guard:
                done[0] = True
    except HandedBack:
        summary = {"run": name, "state": "interrupted", "error": _reasons.get(thread, "handed back")}
    finally:
        stop.set()
        _reasons.pop(thread, None)
        with contextlib.suppress(Exception):
            worker.log_event(TOPIC, {"key": key, "event": "end"})
    return summary


# --- in the driver -----------------------------------------------------------------------------


@dataclass
class _Run:
    entry: Any  # harness.running.plan.Entry, its `out` absolute (a worker's working directory is its own)
    future: Any = None
    key: str = ""
    starts: int = 0  # start events of the current key (Dask restarts a key after a worker death)
    handed_back: bool = False  # the last start's worker let go of it cleanly
    deaths: int = 0  # starts lost with their worker: the attempts spent
    resubmits: int = 0
    worker: str = "?"

    @property
    def spec(self) -> RunSpec:
        return self.entry.spec


def run(
    cluster: Cluster,
    entries: list,
    out: Path,
    progress,
    options: dict[str, Any] | None = None,
    stall_timeout: float | None = None,
) -> None:
    """Run the plan's entries on the cluster until each is finished, failed or stalled; raises DiskFull,
    SchedulerLost, or KeyboardInterrupt (the runs in flight interrupted) like the process pool."""
    timeout = STALL_TIMEOUT if stall_timeout is None else stall_timeout
    Supervisor(_ClusterRun(cluster, entries, out, progress, options or {}), progress, timeout).run()


class _ClusterRun:
    """A grid on a Dask cluster as a supervised backend (`harness.running.supervision.Backend`):
    submit each run, hear from the workers when a run starts or is handed back, count the starts
    lost with their workers against the run's attempts, and collect the summaries. Every timeout
    is on this process's monotonic clock."""

    def __init__(self, cluster: Cluster, entries: list, out: Path, progress, options: dict[str, Any]) -> None:
        self.cluster, self.client, self.progress, self.options = cluster, cluster.client, progress, options
        self.out = Path(out).absolute()  # a worker's working directory is its own
        self.attempts = cluster.attempts
        self.events: queue.Queue = queue.Queue()
        self.ended: set[str] = set()  # keys whose worker is done with them
        self.runs = {e.name: _Run(dataclasses.replace(e, out=self.out)) for e in entries}
        self.by_key: dict[str, _Run] = {}
        self.settled: list[dict[str, Any]] = []  # summaries since the last poll
        self.lost_since: float | None = None

    def on_event(self, event) -> None:
        self.ended.add(event[1].get("key")) if event[1].get("event") == "end" else self.events.put(event[1])

    def submit(self, r: _Run) -> None:
        r.key = f"{r.spec.run_name}#{uuid.uuid4().hex[:8]}"  # a fresh key: Dask remembers a failed one
        r.starts, r.handed_back = 0, False
        self.by_key[r.key] = r
        r.future = self.client.submit(run_on_worker, r.entry.to_dict(), self.options, key=r.key, pure=False)

    def workers(self) -> set[str]:
        try:
            return set(self.client.scheduler_info(n_workers=-1)["workers"])
        except Exception:  # noqa: BLE001 - the scheduler is gone: every worker with it
            return set()

    def checkpoint_at(self, r: _Run) -> int:
        return (results.read_status(self.out / r.spec.run_name) or {}).get("checkpoint_steps") or 0

    def settle(self, r: _Run) -> None:
        """Cancel `r`'s task and wait until no worker runs it: its worker said it let go, or its lock
        has been free for a while (a start can be a moment from taking it, and dies or lets go then)."""
        r.future.cancel()
        deadline, free_since = time.monotonic() + HAND_BACK_WAIT, None
        while time.monotonic() < deadline and r.key not in self.ended:
            free_since = None if results.is_locked(self.out / r.spec.run_name) else free_since or time.monotonic()
            if free_since and time.monotonic() - free_since >= 2.0:
                break
            time.sleep(0.1)

    def fail(self, r: _Run, error: str) -> None:
        del self.runs[r.spec.run_name]
        if r.future is not None and not r.future.done():
            self.settle(r)
        self.settled.append(failure(self.out / r.spec.run_name, r.spec.run_name, error))

    def died(self, r: _Run, how: str, resumes_at: int | None = None) -> bool:
        """A start of `r` was lost with its worker; whether it has attempts left."""
        r.deaths += 1
        if r.deaths >= self.attempts:
            self.fail(
                r,
                f"its worker died under it {r.deaths} time(s) ({how}; last on {r.worker}): killed, "
                f"preempted, a segfault or out of memory; --max-attempts {self.attempts} spent; rerun the "
                "same command to try again",
            )
            return False
        at = self.checkpoint_at(r) if resumes_at is None else resumes_at
        self.progress.say(
            f"{r.spec.run_name}: its worker {r.worker} died ({how}); starting it again, attempt "
            f"{r.deaths + 1} of {self.attempts}, from its checkpoint at {at:,} samples"
        )
        return True

    def begin(self) -> None:
        self.client.subscribe_topic(TOPIC, self.on_event)
        for r in self.runs.values():
            self.submit(r)

    def pending(self) -> bool:
        return bool(self.runs)

    def poll(self, seconds: float) -> list[dict[str, Any]]:
        """Wait for a run's task; hear the workers; collect. A scheduler that does not answer for
        SCHEDULER_GRACE seconds is lost (SchedulerLost)."""
        from distributed import TimeoutError as DaskTimeout
        from distributed import wait

        try:
            wait([r.future for r in self.runs.values()], timeout=seconds, return_when="FIRST_COMPLETED")
        except (DaskTimeout, TimeoutError):
            pass
        except Exception:  # noqa: BLE001 - a client whose scheduler is gone: judged below
            time.sleep(seconds)
        self.hear_workers()
        if self.client.status != "running":
            self.lost_since = self.lost_since or time.monotonic()
            if time.monotonic() - self.lost_since >= SCHEDULER_GRACE:
                raise SchedulerLost(f"lost {self.cluster.where} (no connection for {SCHEDULER_GRACE:.0f} s)")
        else:
            self.lost_since = None
            self.collect()
        settled, self.settled = self.settled, []
        return settled

    def in_flight(self) -> list:
        return [r.entry for r in self.runs.values()]

    def began(self, entry, status: dict[str, Any]) -> bool:
        r = self.runs.get(entry.name)
        return bool(r and r.starts)

    def running(self) -> int:
        return sum(1 for r in self.runs.values() if r.starts and not r.handed_back)

    def leave(self, entry, status: dict[str, Any]) -> str | None:
        """A stalled run's task is cancelled: its worker is told to let go; a stopped one is left to the cluster."""
        r = self.runs.pop(entry.name)
        r.future.cancel()
        return "left to the Dask cluster"

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.client.unsubscribe_topic(TOPIC)

    def hear_workers(self) -> None:
        """The workers' events: a run began (again, after its worker died or handed it back)."""
        while not self.events.empty():
            msg = self.events.get()
            r = self.by_key.get(msg.get("key"))
            if r is None or r.key != msg.get("key") or r.spec.run_name not in self.runs:
                continue
            if msg.get("event") == "handback":
                r.handed_back = True
                continue
            # a leaving worker's own event can be lost with it: the start also says what it found
            r.handed_back = r.handed_back or bool(msg.get("after_hand_back"))
            at = msg.get("checkpoint", 0)
            if r.starts and r.handed_back:
                self.progress.say(
                    f"{r.spec.run_name}: handed back by {r.worker}, which is leaving the cluster; it "
                    f"resumes on {msg.get('worker')} from its checkpoint at {at:,} samples"
                )
            elif r.starts and r.worker not in self.workers():  # the scheduler started it again: its worker died
                if not self.died(r, "the scheduler started it again itself", at):
                    continue
            elif r.starts:  # moved by Dask from a worker that is still there: no death
                self.progress.say(
                    f"{r.spec.run_name}: started again on {msg.get('worker')} by Dask ({r.worker} is "
                    f"still there); it resumes from its checkpoint at {at:,} samples"
                )
            r.starts, r.handed_back, r.worker = r.starts + 1, False, msg.get("worker", "?")

    def collect(self) -> None:
        """The runs whose task is done: recorded, or submitted again where their worker was lost."""
        from distributed.scheduler import KilledWorker

        for r in [r for r in self.runs.values() if r.future.done()]:
            name = r.spec.run_name
            if r.future.status == "finished":
                try:
                    summary = r.future.result()
                except Exception as e:  # noqa: BLE001 - e.g. a result that did not unpickle
                    summary = {"run": name, "state": results.State.FAILED, "error": f"{type(e).__name__}: {e}"}
            elif r.future.status == "error":
                e = r.future.exception()
                if isinstance(e, KilledWorker):
                    self.killed(r)
                    continue
                error = "no space left on device" if disk_full(e) else f"{type(e).__name__}: {e}"
                del self.runs[name]
                self.settled.append(failure(self.out / name, name, error, disk_full(e)))
                continue
            else:  # cancelled, not by us: the scheduler forgot it (restarted): submit it again
                r.resubmits += 1
                self.submit(r)
                continue
            if summary.get("state") == results.State.INTERRUPTED and r.resubmits <= 3 * self.attempts:
                r.resubmits += 1  # its worker left the cluster with it before Dask moved it
                self.submit(r)
                continue
            del self.runs[name]
            self.settled.append(summary)

    def killed(self, r: _Run) -> None:
        """Dask gave up on the task (its workers died): a death if it had begun; submitted again."""
        started = r.starts and not r.handed_back
        if started and not self.died(r, "Dask reported its worker killed"):
            return
        r.resubmits += 1
        if r.resubmits > 3 * self.attempts:
            self.fail(r, "its workers kept dying before it began (see the workers' logs)")
            return
        self.submit(r)

    def stop(self) -> tuple[list[Path], bool]:
        """Cancel every run in flight. Their workers interrupt them (status "interrupted"); one that
        cannot (stopped, or cut off from the scheduler and not yet closing) is marked by the
        supervisor once its lock is free."""
        for r in self.runs.values():
            with contextlib.suppress(Exception):
                r.future.cancel()
        dirs = [self.out / name for name in self.runs]
        _wait_let_go(dirs, HAND_BACK_WAIT)
        return dirs, True


def _wait_let_go(run_dirs: list[Path], seconds: float) -> None:
    """Until no run in `run_dirs` is held by a process (their workers interrupted them), or `seconds`."""
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline and any(results.is_locked(d) for d in run_dirs):
        time.sleep(0.25)
