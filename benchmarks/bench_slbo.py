"""Seconds per SLBO stage at the paper's settings, and where they go.

    python benchmarks/bench_slbo.py [--task halfcheetah] [--n-inner 20] [--algo slbo]

Collects one stage of real data (10,000 steps), then runs the stage's inner iterations and
prints the breakdown: collection, model training, imagined rollouts, TRPO updates (policy step +
value fit). With --n-inner below 20 the stage total is extrapolated linearly and says so.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np
import torch

import algos
from harness.tasks import get_task


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--task", default="halfcheetah")
    parser.add_argument("--algo", default="slbo")
    parser.add_argument("--n-inner", type=int, default=None, help="inner iterations to time (default: all)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    cls, settings = algos.get(args.algo)
    full_inner = settings.n_inner
    n_inner = args.n_inner or full_inner
    settings = dataclasses.replace(settings, n_inner=n_inner)
    algo = cls(get_task(args.task), settings, seed=0)
    start = time.perf_counter()
    algo.learn(settings.samples_per_stage - 1)  # collection only: the stage runs on the last sample
    collect = time.perf_counter() - start
    start = time.perf_counter()
    algo.learn(1)
    stage = time.perf_counter() - start
    rows = algo.pop_diagnostics()
    model = sum(r["seconds_model"] for r in rows)
    imagine = sum(r["seconds_imagine"] for r in rows)
    trpo = sum(r["seconds_trpo"] for r in rows)
    scale = full_inner / n_inner
    print(f"{args.algo} on {args.task}, 1 thread, {n_inner} of {full_inner} inner iterations timed"
          + (f" (x{scale:g} extrapolated)" if scale != 1 else ""))
    print(f"  collection (10k real steps) {collect:7.1f} s")
    print(f"  model training             {model * scale:7.1f} s  ({settings.n_model * full_inner} Adam steps)")
    print(f"  imagined rollouts          {imagine * scale:7.1f} s  "
          f"({settings.n_policy * full_inner * settings.samples_per_update / 1e6:.1f}M imagined steps)")
    print(f"  TRPO updates + value fits  {trpo * scale:7.1f} s  ({settings.n_policy * full_inner} updates)")
    other = stage - model - imagine - trpo
    print(f"  other                      {other * scale:7.1f} s")
    print(f"  seconds per stage          {collect + stage * scale:7.1f} s")


if __name__ == "__main__":
    main()
