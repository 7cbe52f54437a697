"""A real Dask cluster for the tests: `dask scheduler` and `dask worker` as separate OS processes on
127.0.0.1, as a user starts them on a cluster, each stopped by its PID at the end."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

DASK = str(Path(sys.executable).with_name("dask"))
LOOPBACK = "127.0.0.1"


def free_port() -> int:
    with socket.socket() as s:
        s.bind((LOOPBACK, 0))
        return s.getsockname()[1]


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != "Z"


def descendants(pids: set[int]) -> set[int]:
    """The processes below `pids` (a nanny's worker process, its resource tracker)."""
    parents: dict[int, int] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        with contextlib.suppress(OSError, IndexError, ValueError):
            parents[int(stat.parent.name)] = int(stat.read_text().rsplit(")", 1)[1].split()[1])
    found, frontier = set(), set(pids)
    while frontier:
        frontier = {pid for pid, ppid in parents.items() if ppid in frontier} - found
        found |= frontier
    return found


def make_certificates(directory: Path, name: str = "cluster") -> dict[str, str]:
    """A CA and one certificate it signs (for scheduler, workers and client alike), with openssl."""
    directory.mkdir(parents=True, exist_ok=True)
    ca_key, ca, key, csr, cert = (
        str(directory / f"{name}-{part}") for part in ("ca.key", "ca.pem", "key.pem", "req.csr", "cert.pem")
    )

    def openssl(*args: str) -> None:
        subprocess.run(["openssl", *args], check=True, capture_output=True, timeout=60)

    openssl(
        "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", ca_key, "-out", ca, "-days", "2", "-subj", f"/CN={name}-ca"
    )
    openssl(
        "req",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-keyout",
        key,
        "-out",
        csr,
        "-subj",
        f"/CN={name}",
        "-addext",
        f"subjectAltName=IP:{LOOPBACK},DNS:localhost",
    )
    openssl(
        "x509",
        "-req",
        "-in",
        csr,
        "-CA",
        ca,
        "-CAkey",
        ca_key,
        "-CAcreateserial",
        "-out",
        cert,
        "-days",
        "2",
        "-copy_extensions",
        "copy",
    )
    return {"ca": ca, "cert": cert, "key": key}


class DaskProcesses:
    """One scheduler and its workers, each `dask worker --nworkers 1 --nthreads 1` (a nanny and its
    single-threaded worker process), all started in `cwd`, which is not the driver's."""

    def __init__(self, cwd: Path, tls: dict[str, str] | None = None, env: dict[str, str] | None = None) -> None:
        self.cwd, self.tls = cwd, tls
        self.cwd.mkdir(parents=True, exist_ok=True)
        self.env = {**os.environ, **(env or {})}
        if tls:
            self.env["DASK_DISTRIBUTED__COMM__REQUIRE_ENCRYPTION"] = "True"
        self.port = free_port()
        self.scheduler: subprocess.Popen | None = None
        self.workers: list[subprocess.Popen] = []
        self.worker_pids: set[int] = set()  # the worker processes the nannies start: stopped by PID too
        self.logs = open(cwd / "dask.log", "ab")

    @property
    def address(self) -> str:
        return f"{'tls' if self.tls else 'tcp'}://{LOOPBACK}:{self.port}"

    def _tls_args(self) -> list[str]:
        if not self.tls:
            return []
        return ["--tls-ca-file", self.tls["ca"], "--tls-cert", self.tls["cert"], "--tls-key", self.tls["key"]]

    def _start(self, args: list[str]) -> subprocess.Popen:
        return subprocess.Popen(
            [DASK, *args], cwd=self.cwd, env=self.env, stdout=self.logs, stderr=subprocess.STDOUT, start_new_session=True
        )

    def start_scheduler(self) -> None:
        self.scheduler = self._start(
            [
                "scheduler",
                "--host",
                LOOPBACK,
                "--port",
                str(self.port),
                "--no-dashboard",
                "--dashboard-address",
                f"{LOOPBACK}:0",
                *self._tls_args(),
            ]
        )
        deadline = time.time() + 60
        while time.time() < deadline:
            with contextlib.suppress(OSError), socket.create_connection((LOOPBACK, self.port), timeout=1):
                return
            assert self.scheduler.poll() is None, "the scheduler exited; see dask.log"
            time.sleep(0.1)
        raise TimeoutError("the scheduler did not listen within 60 s")

    def start_workers(self, n: int) -> list[subprocess.Popen]:
        new = [
            self._start(
                [
                    "worker",
                    self.address,
                    "--nworkers",
                    "1",
                    "--nthreads",
                    "1",
                    "--host",
                    LOOPBACK,
                    "--no-dashboard",
                    "--dashboard-address",
                    f"{LOOPBACK}:0",
                    "--local-directory",
                    str(self.cwd / "dask-scratch"),
                    *self._tls_args(),
                ]
            )
            for _ in range(n)
        ]
        self.workers += new
        return new

    def client(self):
        from distributed import Client
        from distributed.security import Security

        security = None
        if self.tls:
            security = Security(
                tls_ca_file=self.tls["ca"],
                tls_client_cert=self.tls["cert"],
                tls_client_key=self.tls["key"],
                require_encryption=True,
            )
        return Client(self.address, timeout=30, security=security)

    def wait_for_workers(self, n: int, timeout: float = 60) -> dict[str, int]:
        """The scheduler's workers once there are `n`: {address: pid}."""
        with self.client() as client:
            client.wait_for_workers(n, timeout=timeout)
            pids = client.run(os.getpid)
        self.worker_pids |= set(pids.values())
        return pids

    def kill_scheduler(self) -> None:
        os.kill(self.scheduler.pid, signal.SIGKILL)
        self.scheduler.wait(10)

    def stop(self) -> None:
        """Every process started here, by its PID, with the worker processes the nannies started:
        SIGKILL (nothing of theirs is kept)."""
        procs = [p for p in self.workers + [self.scheduler] if p is not None]
        pids = {p.pid for p in procs if p.poll() is None} | {pid for pid in self.worker_pids if alive(pid)}
        pids |= descendants(pids)
        for pid in pids:
            with contextlib.suppress(OSError):
                os.kill(pid, signal.SIGKILL)
        for p in procs:
            with contextlib.suppress(subprocess.TimeoutExpired):
                p.wait(10)
        deadline = time.time() + 10
        while time.time() < deadline and any(alive(pid) for pid in pids):
            time.sleep(0.05)
        self.logs.close()

    def __enter__(self) -> DaskProcesses:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def start_cluster(
    cwd: Path, workers: int = 2, tls: dict[str, str] | None = None, env: dict[str, str] | None = None
) -> DaskProcesses:
    cluster = DaskProcesses(cwd, tls, env)
    try:
        cluster.start_scheduler()
        cluster.start_workers(workers)
        cluster.wait_for_workers(workers)
    except BaseException:
        cluster.stop()
        raise
    return cluster
