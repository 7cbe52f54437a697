"""The cluster path against a real Dask cluster: a scheduler and workers as their own processes on
127.0.0.1 (tests/cluster_fixtures.py), the driver as a user runs it, and what each can lose: a worker
(kill -9, a run that kills every worker it gets, a clean retire), the scheduler, the driver."""

from __future__ import annotations

import csv
import io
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

pytest.importorskip("distributed")

from cluster_fixtures import make_certificates, start_cluster  # noqa: E402

# `heavy` (make test-fast skips them): the tests with a cluster of processes; the option checks and the job script are fast.
heavy = pytest.mark.heavy

TOY = ["--envs", "point", "--eval-episodes", "2"]
# random and TRPO on the toy task: seconds a run; the grid the cluster's eval.csv must equal the serial one's
GRID = ["run", "--algos", "random,trpo", "--preset", "tiny", *TOY]
# a paced run (tests/plugin_algos.py): 4 evaluations 0.3 s apart, long enough to kill between two checkpoints
PACED = ["run", "--algos", "paced", "--set", "paced.pause=0.3", "--steps", "2000", "--eval-every", "500", *TOY]
PACED_STEPS = [str(s) for s in range(0, 2001, 500)]
PACED_RUN = "point/paced@pause=0.3/seed0"


def harness(*args: str, cwd: Path, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "harness.cli", *args], capture_output=True, text=True, cwd=cwd, timeout=timeout)


def start_harness(*args: str, cwd: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "harness.cli", *args], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=cwd
    )


def status(out: Path, run: str) -> dict:
    try:
        return json.loads((out / run / "status.json").read_text())
    except (OSError, ValueError):
        return {}


def wait_for(predicate, seconds: float, what: str) -> None:
    deadline = time.time() + seconds
    while time.time() < deadline:
        if predicate():
            return
        time.sleep(0.1)
    pytest.fail(f"{what}: not within {seconds:.0f} s")


def rows(data: bytes, drop: tuple[str, ...] = ("wall_time",)) -> list[dict[str, str]]:
    """eval.csv's rows as their text, but for the seconds they took (and `drop`)."""
    return [{k: v for k, v in row.items() if k not in drop} for row in csv.DictReader(io.StringIO(data.decode()))]


def evals(out: Path) -> dict[str, list[dict[str, str]]]:
    return {str(p.parent.relative_to(out)): rows(p.read_bytes()) for p in sorted(out.glob("**/eval.csv"))}


def kill_when_past_checkpoint(out: Path, run: str, samples: int, sig: int = signal.SIGKILL, after: float = 0.0) -> int:
    """Signal the process running `run` once a start of it later than `after` has its checkpoint at
    `samples` or more (the next is a pause away); returns its pid."""
    wait_for(
        lambda: status(out, run).get("checkpoint_steps", 0) >= samples and status(out, run).get("started", 0) > after,
        60,
        f"{run} checkpointed {samples}",
    )
    pid = status(out, run)["pid"]
    if sig:
        os.kill(pid, sig)
    return pid


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """Two single-threaded workers whose working directory is not the driver's, and a scheduler with
    a configuration of its own the driver cannot change: it restarts a task after one worker death
    itself, and answers the second with KilledWorker (allowed-failures 1; Dask's default is 3)."""
    c = start_cluster(
        tmp_path_factory.mktemp("cluster") / "worker-cwd", env={"DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": "1"}
    )
    yield c
    c.stop()


@pytest.fixture(scope="module")
def serial_paced(tmp_path_factory) -> bytes:
    """The paced run's eval.csv, uninterrupted."""
    driver = tmp_path_factory.mktemp("serial-paced")
    r = CliRunner().invoke(main, [*PACED[:4], "paced.pause=0", *PACED[5:], "--out", str(driver / "out"), "--executor", "serial"])
    assert r.exit_code == 0, r.output
    return (driver / "out/point/paced@pause=0.0/seed0/eval.csv").read_bytes()


@heavy
def test_cluster_grid_writes_what_the_serial_grid_writes(cluster, tmp_path):
    """Every run's eval.csv on a cluster of processes over TCP equals the serial executor's, and lands
    in the driver's relative --out although the workers' working directory is another.

    Planted bugs that fail it: --out passed to the workers as given (relative: the runs land in the
    workers' directory); a run's seed or settings lost on the way to a worker."""
    (tmp_path / "dask").mkdir()
    r = CliRunner().invoke(main, [*GRID, "--out", str(tmp_path / "serial/out"), "--executor", "serial"])
    assert r.exit_code == 0, r.output
    r = harness(*GRID, "--out", "out", "--executor", "dask", "--address", cluster.address, cwd=tmp_path / "dask")
    assert r.returncode == 0, r.stdout + r.stderr
    serial, dask = evals(tmp_path / "serial/out"), evals(tmp_path / "dask/out")
    assert len(serial) == 2 and serial == dask
    assert not list(cluster.cwd.glob("**/eval.csv")), "a worker wrote into its own working directory"
    assert {status(tmp_path / "dask/out", run)["pid"] for run in dask} <= cluster.worker_pids  # the workers ran them


@heavy
def test_preempted_run_resumes_and_a_run_that_kills_its_workers_fails(cluster, serial_paced, tmp_path):
    """Kills: the worker process of a paced run (kill -9, between two checkpoints), and, in the same
    grid, every worker a `failing` run (os._exit) is given. The paced run starts again by itself (the
    terminal says so), resumes from its checkpoint, and its eval.csv equals an uninterrupted run's, no
    row lost or repeated; the failing run is failed after --max-attempts (3) starts, with its reason,
    counted alike whether the scheduler restarted it itself or gave up on it (KilledWorker, resubmitted).

    Planted bugs that fail it: a worker death failing the run at once; a restart that starts over (its
    rows come twice, no "resumed" in run.log); attempts not counted on a scheduler that restarts the
    task itself (the failing run is started more than three times)."""
    driver = start_harness(
        *PACED,
        "--algos",
        "paced,failing",
        "--set",
        "failing.failure=exit",
        "--out",
        "out",
        "--executor",
        "dask",
        "--address",
        cluster.address,
        cwd=tmp_path,
    )
    try:
        killed = kill_when_past_checkpoint(tmp_path / "out", PACED_RUN, 500)
        output, _ = driver.communicate(timeout=120)
    finally:
        driver.kill()
    print(output)
    assert driver.returncode == 1, output  # the failing run failed
    paced = [line for line in output.splitlines() if line.startswith(PACED_RUN + ": its worker")]
    assert len(paced) == 1 and "died" in paced[0] and "attempt 2 of 3, from its checkpoint at " in paced[0], output
    # the failing run's deaths, each said: the scheduler restarts its task once, then gives up (KilledWorker) and
    # the harness submits it again under a new key; which death comes by which way depends on timing
    failing = [line for line in output.splitlines() if line.startswith("point/failing@failure=exit/seed0: its worker")]
    assert len(failing) == 2 and "attempt 2 of 3" in failing[0] and "attempt 3 of 3" in failing[1], output
    assert "(Dask reported its worker killed" in output
    assert f"finished {PACED_RUN}" in output
    log = (tmp_path / "out" / PACED_RUN / "run.log").read_text()
    assert "resumed from its checkpoint at " in log
    assert status(tmp_path / "out", PACED_RUN)["pid"] != killed
    resumed = rows((tmp_path / "out" / PACED_RUN / "eval.csv").read_bytes(), drop=("wall_time", "variant"))
    assert resumed == rows(serial_paced, drop=("wall_time", "variant"))
    assert [r["steps"] for r in resumed] == PACED_STEPS
    failing = status(tmp_path / "out", "point/failing@failure=exit/seed0")
    assert failing["state"] == "failed" and "its worker died under it 3 time(s)" in failing["error"], failing
    assert "--max-attempts 3 spent" in failing["error"]
    assert len(cluster.wait_for_workers(2)) >= 2  # the nannies restarted the killed workers


@heavy
def test_a_killed_driver_leaves_no_run_marked_running(cluster, serial_paced, tmp_path):
    """Kills the driver with kill -9, then its rerun with SIGTERM, each while the run is between
    checkpoints on a worker: each time the worker lets go of the run within seconds and `harness
    status` shows it interrupted (not running, nor stopped); the third command resumes it to the
    uninterrupted run's eval.csv.

    Planted bugs that fail it: a worker that goes on running a run no driver waits for (the rerun
    finds it busy); a SIGTERM'd driver that marks a run interrupted that its worker still runs."""
    out = tmp_path / "out"
    args = [*PACED, "--out", str(out), "--executor", "dask", "--address", cluster.address]
    for sig, checkpoint in ((signal.SIGKILL, 500), (signal.SIGTERM, 1000)):
        begun = time.time()
        driver = start_harness(*args, cwd=tmp_path)
        try:
            kill_when_past_checkpoint(out, PACED_RUN, checkpoint, sig=0, after=begun)  # only waits
            os.kill(driver.pid, sig)
            driver.communicate(timeout=60)
        finally:
            driver.kill()
        assert driver.returncode == (-9 if sig == signal.SIGKILL else 143)
        wait_for(lambda: status(out, PACED_RUN).get("state") == "interrupted", 20, "the run marked interrupted")
        r = CliRunner().invoke(main, ["status", str(out)])
        state = r.output.splitlines()[1].split()[1]
        assert state == "interrupted", r.output
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 0, r.output
    assert (out / PACED_RUN / "run.log").read_text().count("resumed from its checkpoint at ") == 2
    assert rows((out / PACED_RUN / "eval.csv").read_bytes(), ("wall_time", "variant")) == rows(
        serial_paced, ("wall_time", "variant")
    )


@heavy
def test_a_late_worker_gets_work_and_a_retired_one_hands_its_run_back(cluster, tmp_path):
    """Kills nothing; a worker joins mid-grid and another is retired (client.retire_workers) while
    running a run: the late worker runs one of the grid's runs, and the retired worker's run is
    interrupted there and resumes elsewhere from its checkpoint, the terminal saying so, without
    spending an attempt.

    Planted bugs that fail it: a retired worker that goes on running its run (the restart elsewhere
    finds it busy and is skipped); a hand-back counted as a worker death."""
    out = tmp_path / "out"
    # runs of 4 s: the third waits for a worker, and the late one starts within that
    names = [f"point/paced@pause=1.0/seed{i}" for i in range(3)]
    driver = start_harness(
        *PACED,
        "--set",
        "paced.pause=1.0",
        "--seeds",
        "3",
        "--max-attempts",
        "1",
        "--out",
        str(out),
        "--executor",
        "dask",
        "--address",
        cluster.address,
        cwd=tmp_path,
    )
    try:
        wait_for(lambda: sum(status(out, run).get("state") == "running" for run in names) >= 2, 60, "two runs running")
        before = set(cluster.wait_for_workers(2))
        cluster.start_workers(1)
        late = set(cluster.wait_for_workers(len(before) + 1)) - before
        retire = next(run for run in names if status(out, run).get("state") == "running")
        retired_pid = kill_when_past_checkpoint(out, retire, 500, sig=0)
        with cluster.client() as client:
            address = next(a for a, pid in client.run(os.getpid).items() if pid == retired_pid)
            client.retire_workers([address])
        output, _ = driver.communicate(timeout=90)
    finally:
        driver.kill()
    print(output)
    assert driver.returncode == 0, output
    assert f"{retire}: handed back by {address}, which is leaving the cluster; it resumes on " in output
    assert "died" not in output
    hosts = {status(out, run)["pid"] for run in names}
    with cluster.client() as client:
        late_pids = {pid for a, pid in client.run(os.getpid).items() if a in late}
    assert hosts & late_pids, "the late worker ran none of the runs"
    assert "resumed from its checkpoint at " in (out / retire / "run.log").read_text()
    for run in names:
        assert [r["steps"] for r in rows((out / run / "eval.csv").read_bytes())] == PACED_STEPS


@heavy
def test_grid_over_mutual_tls_and_a_client_without_certificates_is_refused(tmp_path):
    """Kills nothing: a scheduler and worker that require encryption and client certificates (made
    here with openssl). The grid runs over tls://; a client without certificates, and one with a
    certificate another CA signed, are refused with one line (exit 2) and nothing written.

    Planted bugs that fail it: the TLS options not passed to Dask (refused); a client without
    certificates that hangs for Dask's connect timeout or prints Dask's traceback."""
    certs = make_certificates(tmp_path / "certs")
    rogue = make_certificates(tmp_path / "rogue", "rogue")
    with start_cluster(tmp_path / "worker-cwd", workers=1, tls=certs) as tls:
        assert tls.address.startswith("tls://")
        args = [*GRID[:2], "random", *GRID[3:], "--executor", "dask", "--address", tls.address]
        r = CliRunner().invoke(
            main,
            [
                *args,
                "--out",
                str(tmp_path / "out"),
                "--tls-ca-file",
                certs["ca"],
                "--tls-cert",
                certs["cert"],
                "--tls-key",
                certs["key"],
            ],
        )
        assert r.exit_code == 0, r.output
        assert status(tmp_path / "out", "point/random/seed0")["state"] == "finished"
        import dask

        tls_config = {
            "distributed.comm.tls.ca-file": certs["ca"],
            "distributed.comm.tls.client.cert": certs["cert"],
            "distributed.comm.tls.client.key": certs["key"],
            "distributed.comm.require-encryption": True,
        }
        with dask.config.set(tls_config):  # the certificates from Dask's configuration instead
            r = CliRunner().invoke(main, [*args, "--out", str(tmp_path / "out-config"), "--seed-list", "1"])
        assert r.exit_code == 0, r.output
        assert status(tmp_path / "out-config", "point/random/seed1")["state"] == "finished"
        for name, extra, says in [
            ("none", [], "--address tls:// needs certificates: --tls-ca-file, --tls-cert, --tls-key, or Dask's"),
            (
                "rogue",
                ["--tls-ca-file", rogue["ca"], "--tls-cert", rogue["cert"], "--tls-key", rogue["key"]],
                f"the Dask scheduler at {tls.address} refused the TLS connection",
            ),
        ]:
            started = time.time()
            r = CliRunner().invoke(main, [*args, "--out", str(tmp_path / f"out-{name}"), *extra])
            assert r.exit_code == 2 and len(r.output.strip().splitlines()) == 1, r.output
            assert r.output.startswith("harness: error: ") and says in r.output and time.time() - started < 20
            assert not (tmp_path / f"out-{name}").exists()


@heavy
def test_scheduler_killed_mid_grid_is_one_line_and_a_new_one_resumes(cluster, serial_paced, tmp_path):
    """Kills the scheduler (kill -9) mid-grid: the driver says so in one line and exits 1 within
    seconds, leaving no run marked running; the same command against a new scheduler on the same
    address (and new workers: Dask's workers close with their scheduler) resumes the run.

    Runs last in this module: it replaces the module's scheduler and workers.

    Planted bugs that fail it: a driver that waits forever on futures of a scheduler that is gone; one
    that prints Dask's reconnect errors and traceback; runs left "running" behind it."""
    out = tmp_path / "out"
    args = [*PACED, "--out", str(out), "--executor", "dask", "--address", cluster.address]
    driver = start_harness(*args, cwd=tmp_path)
    try:
        kill_when_past_checkpoint(out, PACED_RUN, 500, sig=0)
        cluster.kill_scheduler()
        killed = time.time()
        output, _ = driver.communicate(timeout=60)
    finally:
        driver.kill()
    took = time.time() - killed
    print(output, f"exited {took:.1f} s after the scheduler was killed")
    assert driver.returncode == 1 and took < 30, output
    errors = [line for line in output.splitlines() if "error" in line.lower() or "Traceback" in line]
    assert len(errors) == 1 and errors[0].startswith(f"harness: error: lost the Dask scheduler at {cluster.address}")
    wait_for(lambda: status(out, PACED_RUN).get("state") == "interrupted", 20, "the run marked interrupted")
    cluster.start_scheduler()
    cluster.start_workers(1)
    cluster.wait_for_workers(1)
    r = CliRunner().invoke(main, args)
    assert r.exit_code == 0, r.output
    assert "resumed from its checkpoint at " in (out / PACED_RUN / "run.log").read_text()
    assert rows((out / PACED_RUN / "eval.csv").read_bytes(), ("wall_time", "variant")) == rows(
        serial_paced, ("wall_time", "variant")
    )


def test_slurm_job_script_runs_single_threaded_workers_on_our_python(monkeypatch):
    """Kills nothing (no Slurm needed): the job script SLURMCluster submits for --executor slurm asks
    for the partition, account, walltime and cores given, starts one single-threaded worker per
    core on this Python, and sets the BLAS/OpenMP threads and the plugins the driver has.

    Planted bugs that fail it: workers with `cores` threads each (one run's threads fight another's);
    the worker command on the system's python (no harness there)."""
    import dask
    import dask_jobqueue  # noqa: F401 - its configuration's defaults, before ours is set

    from harness.running import dask_cluster

    opts = dask_cluster.ClusterOptions(slurm_partition="short", slurm_account="rl-lab", slurm_walltime="04:00:00", slurm_cores=4)
    with dask.config.set({"jobqueue.slurm.scheduler-options": {"host": "127.0.0.1"}}):
        cluster = dask_cluster.slurm_cluster(1, opts)
    try:
        script = cluster.job_script()
    finally:
        cluster.close()
    for line in (
        "#SBATCH -p short",
        "#SBATCH -A rl-lab",
        "#SBATCH -t 04:00:00",
        "#SBATCH --cpus-per-task=4",
        "export OMP_NUM_THREADS=1",
        "export MKL_NUM_THREADS=1",
        "export OPENBLAS_NUM_THREADS=1",
        f"export HARNESS_PLUGINS={os.environ['HARNESS_PLUGINS']!r}",
    ):
        assert line in script.splitlines(), script
    worker = next(line for line in script.splitlines() if "dask_worker" in line)
    assert worker.startswith(f"{sys.executable} -m distributed.cli.dask_worker tcp://127.0.0.1:")
    assert "--nthreads 1" in worker and "--nworkers 4" in worker, worker


@pytest.mark.parametrize(
    "args, says",
    [
        (["--executor", "slurm", "--slurm-cores", "0"], "--slurm-cores must be at least 1, got 0"),
        (["--slurm-partition", "short"], "--slurm-* options need --executor slurm"),
        (["--executor", "dask", "--max-attempts", "0"], "--max-attempts must be at least 1, got 0"),
        (["--executor", "dask", "--tls-cert", "c.pem"], "need --executor dask --address tls://HOST:PORT"),
        (
            ["--executor", "dask", "--address", "tls://127.0.0.1:1", "--tls-ca-file", "/nonexistent", "--tls-cert", "/x"],
            "--tls-ca-file /nonexistent: not a readable file",
        ),
    ],
)
def test_cluster_options_that_cannot_work_are_one_line(tmp_path, args, says):
    r = CliRunner().invoke(main, ["run", "--algos", "random", *TOY, "--out", str(tmp_path / "out"), *args])
    assert r.exit_code == 2 and len(r.output.strip().splitlines()) == 1 and says in r.output, r.output
    assert not (tmp_path / "out").exists()
