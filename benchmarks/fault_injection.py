"""Fault injection (not a test): run a grid while killing random workers, then check that every
run finished exactly once and every CSV is well-formed.

    python benchmarks/fault_injection.py [--kills 10] [--interval 3] [--out /tmp/faults]

The grid (TRPO and random on point and swimmer) is run with `harness run`; every `--interval`
seconds a random worker process of it is killed with SIGKILL. When the command ends, it is
rerun (resuming) until every run is finished. Finally each run's eval.csv must have one row per
evaluation step, strictly increasing, and its status must say finished.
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

GRID = ["--algos", "trpo,random", "--envs", "point,swimmer", "--seeds", "4", "--steps", "20k",
        "--eval-every", "2k", "--eval-episodes", "2", "--workers", "2", "--set", "trpo.samples_per_update=1000"]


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


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--kills", type=int, default=10)
    parser.add_argument("--interval", type=float, default=3.0)
    parser.add_argument("--out", default="/tmp/faults")
    args = parser.parse_args()
    out = Path(args.out)
    shutil.rmtree(out, ignore_errors=True)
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
    bad = []
    for run in runs:
        status = json.loads((run / "status.json").read_text())
        with open(run / "eval.csv") as f:
            steps = [int(r["steps"]) for r in csv.DictReader(f)]
        expected = list(range(0, 20_001, 2_000))
        if status["state"] != "finished" or steps != expected:
            bad.append((str(run), status["state"], steps))
    print(f"{len(runs)} runs, {kills} workers killed, {attempts} harness invocations; "
          f"{len(runs) - len(bad)} finished exactly once with well-formed CSVs")
    for b in bad:
        print("BAD", *b)
    sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
