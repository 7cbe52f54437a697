"""No process outlives the driver; Dask listens only where asked."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

from harness.cli import main

# heavy (`make test-fast` skips them): drivers, workers and Dask clusters in subprocesses.
pytestmark = pytest.mark.heavy

# Long enough (about 2 x 200 s of swimmer steps) that both workers are still busy when the driver dies.
LONG_GRID = [
    "run",
    "--algos",
    "random",
    "--envs",
    "swimmer",
    "--seeds",
    "2",
    "--steps",
    "1M",
    "--eval-every",
    "100k",
    "--eval-episodes",
    "1",
    "--workers",
    "2",
]


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != "Z"  # a zombie has exited; only its parent's reaping is left


def _start_grid(out: Path) -> tuple[subprocess.Popen, list[int]]:
    """The driver and the pids of its two workers, once both have started a run."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "harness.cli", *LONG_GRID, "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    deadline = time.time() + 120
    while time.time() < deadline:
        pids = []
        for path in out.glob("swimmer/random/seed*/status.json"):
            try:
                pids.append(json.loads(path.read_text())["pid"])
            except (ValueError, KeyError):
                pass
        if len(pids) == 2:
            return proc, pids
        time.sleep(0.2)
    proc.kill()
    pytest.fail("the workers did not start their runs within 120 s")


def _gone_within(pids: list[int], seconds: float) -> bool:
    deadline = time.time() + seconds
    while time.time() < deadline and any(_alive(p) for p in pids):
        time.sleep(0.2)
    return not any(_alive(p) for p in pids)


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads /proc")
@pytest.mark.parametrize("how", ["kill -9", "SIGTERM"])
def test_workers_die_with_the_driver(tmp_path, how):
    proc, workers = _start_grid(tmp_path)
    try:
        proc.send_signal(signal.SIGKILL if how == "kill -9" else signal.SIGTERM)
        out, _ = proc.communicate(timeout=30)  # orphans holding the pipe would block this
        assert _gone_within(workers, 15), f"workers {workers} outlived the driver"
        if how == "SIGTERM":  # handled as Ctrl-C: runs marked interrupted, exit 128 + 15
            assert proc.returncode == 143, out
            states = {json.loads(p.read_text())["state"] for p in tmp_path.glob("swimmer/random/seed*/status.json")}
            assert states == {"interrupted"}
    finally:
        proc.kill()
        for pid in workers:  # only the processes this test started
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)


def test_local_dask_cluster_serves_no_dashboard_unless_asked():
    pytest.importorskip("distributed")
    from harness.running import dask_cluster

    cluster = dask_cluster.local_cluster(0, 1)  # a scheduler without workers suffices
    try:
        scheduler = cluster.client.cluster.scheduler
        sockets = getattr(scheduler.http_server, "_sockets", {}).values()
        listening = [s.getsockname() for s in sockets if s.fileno() != -1]  # a stopped server's are closed
        assert listening == [], f"Dask's HTTP server listens on {listening}"
    finally:
        cluster.close()


def test_unreachable_dask_scheduler_is_one_line_fast(tmp_path):
    pytest.importorskip("distributed")
    started = time.time()
    r = CliRunner().invoke(
        main,
        [
            "run",
            "--algos",
            "random",
            "--envs",
            "point",
            "--steps",
            "1000",
            "--eval-every",
            "500",
            "--executor",
            "dask",
            "--address",
            "tcp://127.0.0.1:1",
            "--out",
            str(tmp_path / "out"),
        ],
    )
    assert r.exit_code == 2 and len(r.output.strip().splitlines()) == 1, r.output
    assert "cannot reach the Dask scheduler" in r.output and time.time() - started < 20
    assert not (tmp_path / "out").exists()
