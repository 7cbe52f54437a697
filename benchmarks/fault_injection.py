"""Fault injection (not a test): run a grid while killing random workers, then check that every
run finished exactly once and every CSV is well-formed.

    python benchmarks/fault_injection.py [--kills 10] [--interval 3] [--out /tmp/faults]
    python benchmarks/fault_injection.py --driver kill    # or --driver term
    python benchmarks/fault_injection.py --disk-full

The grid (TRPO and random on point and swimmer) is run with `harness run`; every `--interval`
seconds a random worker process of it is killed with SIGKILL. When the command ends, it is
rerun (resuming) until every run is finished. Finally each run's eval.csv must have one row per
evaluation step, strictly increasing, and its status must say finished.

`--driver kill|term` instead kills the driver (SIGKILL or SIGTERM) once both workers run, checks
that no process of the grid is left 15 s later (and for SIGTERM: exit 143, runs interrupted),
then resumes to the end. `--disk-full` runs the grid on a small tmpfs (its own mount namespace,
through `unshare` where not root) that fills up mid-grid: the command must stop with one line,
the run that hit the wall must say "no space left on device", no temp file may be left; after
space is freed, rerunning resumes to the end. Where no tmpfs can be mounted it runs the simulated
ENOSPC test (tests/test_faults_data.py) instead.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

GRID = [
    "--algos",
    "trpo,random",
    "--envs",
    "point,swimmer",
    "--seeds",
    "4",
    "--steps",
    "20k",
    "--eval-every",
    "2k",
    "--eval-episodes",
    "2",
    "--workers",
    "2",
    "--set",
    "trpo.samples_per_update=1000",
]
# Faster (point only), for the driver and disk-full faults: each run a few seconds.
SMALL_GRID = [*GRID[:2], "--envs", "point", "--seeds", "2", *GRID[6:]]
# tmpfs space left for the grid: a run takes about 40 kB (4 kB pages), its checkpoint tens of kB.
DISK_LEFT = 120_000


def children(pid: int) -> list[int]:
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def check_finished(out: Path) -> list[tuple]:
    """Every run finished, with one eval row per evaluation step: the (run, state, steps) that are not."""
    bad = []
    for run in sorted(p.parent for p in out.glob("**/status.json")):
        status = json.loads((run / "status.json").read_text())
        with open(run / "eval.csv") as f:
            steps = [int(r["steps"]) for r in csv.DictReader(f)]
        if status["state"] != "finished" or steps != list(range(0, 20_001, 2_000)):
            bad.append((str(run), status["state"], steps))
    return bad


def alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


def resume_to_the_end(cmd: list[str]) -> None:
    r = subprocess.run(cmd, capture_output=True, text=True)
    bad = check_finished(Path(cmd[cmd.index("--out") + 1]))
    print(f"rerun: exit {r.returncode}; {'every run finished once with well-formed CSVs' if not bad else bad}")
    if r.returncode or bad:
        sys.exit(1)


def driver_fault(out: Path, how: str) -> None:
    cmd = [sys.executable, "-m", "harness.cli", "run", *SMALL_GRID, "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.time() + 300  # spawning two workers that import torch takes a while on a busy machine
    while time.time() < deadline:
        running = [p for p in out.glob("**/status.json") if json.loads(p.read_text() or "{}").get("state") == "running"]
        if len(running) >= 2:
            break
        time.sleep(0.2)
    else:
        proc.kill()
        sys.exit("no two runs were running after 300 s")
    grid = children(proc.pid)  # the workers and multiprocessing's resource tracker
    proc.send_signal(signal.SIGKILL if how == "kill" else signal.SIGTERM)
    output, _ = proc.communicate(timeout=60)
    time.sleep(15)
    left = [pid for pid in grid if alive(pid)]
    states = sorted({json.loads(p.read_text())["state"] for p in out.glob("**/status.json")})
    print(
        f"driver {'kill -9' if how == 'kill' else 'SIGTERM'}: exit {proc.returncode}, {len(grid)} processes of the "
        f"grid, {len(left)} left after 15 s; run states {states}; last line: {output.strip().splitlines()[-1]!r}"
    )
    for pid in left:
        os.kill(pid, signal.SIGKILL)
    if left or (how == "term" and (proc.returncode != 143 or "running" in states)):
        sys.exit(1)
    resume_to_the_end(cmd)


def disk_full_inside(out: Path) -> None:
    """In a private mount namespace: a tmpfs at `out`, nearly filled, then the grid."""
    out.mkdir(parents=True, exist_ok=True)
    subprocess.run(["mount", "-t", "tmpfs", "-o", "size=16m", "tmpfs", str(out)], check=True)
    filler = out / "filler"
    free = shutil.disk_usage(out).free
    with open(filler, "wb") as f:  # leave room for the first checkpoints only
        f.write(b"\0" * (free - DISK_LEFT))
    cmd = [sys.executable, "-m", "harness.cli", "run", *SMALL_GRID, "--out", str(out)]
    r = subprocess.run(cmd, capture_output=True, text=True)
    errors = [x for x in r.stderr.splitlines() if x.startswith("harness: error")]
    states = [json.loads(p.read_text()) for p in out.glob("**/status.json")]
    full = [s for s in states if "no space left on device" in (s.get("error") or "")]
    temps = [str(p) for p in out.glob("**/*.tmp")]
    print(
        f"disk full: exit {r.returncode}; error lines {errors}; traceback: {'Traceback' in r.stdout + r.stderr}; "
        f"{len(full)} run(s) failed with 'no space left on device'; states {sorted({s['state'] for s in states})}; "
        f"temp files left: {temps}"
    )
    ok = (
        r.returncode == 1
        and len(errors) == 1
        and "Traceback" not in r.stderr
        and full
        and not temps
        and not any(s["state"] == "running" for s in states)
    )
    filler.unlink()  # space freed
    resume_to_the_end(cmd)
    if not ok:
        sys.exit(1)


def disk_full(out: Path) -> None:
    me = [sys.executable, __file__, "--disk-full-inside", str(out)]
    wrap = ["unshare", "--mount"] if os.geteuid() == 0 else ["unshare", "--user", "--map-root-user", "--mount"]
    probe = subprocess.run([*wrap, "true"], capture_output=True)
    if shutil.which("unshare") and probe.returncode == 0:
        sys.exit(subprocess.run([*wrap, *me]).returncode)
    print("no tmpfs can be mounted here; running the simulated ENOSPC test instead")
    test = Path(__file__).resolve().parent.parent / "tests/test_faults_data.py"
    sys.exit(
        subprocess.run(
            [sys.executable, "-m", "pytest", "-q", f"{test}::test_disk_full_fails_the_run_stops_the_grid_and_the_rerun_resumes"]
        ).returncode
    )


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--kills", type=int, default=10)
    parser.add_argument("--interval", type=float, default=3.0)
    parser.add_argument("--out", default="/tmp/faults")
    parser.add_argument("--driver", choices=["kill", "term"], help="kill the driver instead of workers")
    parser.add_argument("--disk-full", action="store_true", help="fill a small tmpfs mid-grid")
    parser.add_argument("--disk-full-inside", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.disk_full_inside:
        return disk_full_inside(Path(args.disk_full_inside))
    out = Path(args.out)
    shutil.rmtree(out, ignore_errors=True)
    if args.driver:
        return driver_fault(out, args.driver)
    if args.disk_full:
        return disk_full(out)
    cmd = [sys.executable, "-m", "harness.cli", "run", *GRID, "--out", str(out)]
    rng = random.Random(0)
    kills = attempts = 0
    while True:
        attempts += 1
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        while proc.poll() is None:
            time.sleep(args.interval)
            if kills < args.kills:
                # The pool's workers are the grandchildren-or-children of the driver.
                workers = [c for c in children(proc.pid) if "resource_tracker" not in Path(f"/proc/{c}/cmdline").read_text()]
                if workers:
                    os.kill(rng.choice(workers), signal.SIGKILL)
                    kills += 1
        if proc.returncode == 0:
            break
        if attempts > args.kills + 5:
            sys.exit(f"gave up after {attempts} attempts")
    runs = sorted(p.parent for p in out.glob("**/status.json"))
    bad = check_finished(out)
    print(
        f"{len(runs)} runs, {kills} workers killed, {attempts} harness invocations; "
        f"{len(runs) - len(bad)} finished exactly once with well-formed CSVs"
    )
    for b in bad:
        print("BAD", *b)
    sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
