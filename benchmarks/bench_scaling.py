"""The same CPU-bound grid with 1 and 2 workers: throughput ratio of the process pool.

    python benchmarks/bench_scaling.py [--algo trpo] [--env halfcheetah] [--runs 4] [--steps 20k]

Run it on an otherwise idle machine; it prints wall time and samples/s for each worker count.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from harness.running.executor import run_grid
from harness.running.grid import build_grid, parse_count


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--algo", default="trpo")
    parser.add_argument("--env", default="halfcheetah")
    parser.add_argument("--runs", type=int, default=4)
    parser.add_argument("--steps", default="20k")
    args = parser.parse_args()
    budget = parse_count(args.steps)
    specs = build_grid([args.algo], [args.env], list(range(args.runs)), budget, {}, budget, 2)
    rates = {}
    for workers in (1, 2):
        with tempfile.TemporaryDirectory() as out:
            start = time.perf_counter()
            outcome = run_grid(specs, Path(out), workers=workers, echo=lambda _: None)
            wall = time.perf_counter() - start
            assert not outcome.failed, outcome
        rates[workers] = args.runs * budget / wall
        print(
            f"{workers} worker(s): {args.runs} runs of {args.algo} on {args.env} x {budget} samples "
            f"in {wall:.1f}s = {rates[workers]:.0f} samples/s"
        )
    print(f"throughput ratio 2 workers / 1 worker: {rates[2] / rates[1]:.2f}x")


if __name__ == "__main__":
    main()
