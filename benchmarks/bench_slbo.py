"""Seconds per SLBO stage at the paper's settings, and where they go.

    python benchmarks/bench_slbo.py [--task halfcheetah] [--n-inner 20] [--algo slbo] [--profile]

Collects one stage of real data (10,000 steps), then runs the stage's inner iterations and
prints the breakdown: collection, model training, imagined rollouts, TRPO policy steps, value
fits. With --n-inner below 20 the stage total is extrapolated linearly and says so. --profile
runs the timed inner iterations under torch's profiler and also prints the operators that took
the most time (the profiler's overhead inflates that run's totals).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import time

import torch

import algos
from harness.tasks import get_task


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--task", default="halfcheetah")
    parser.add_argument("--algo", default="slbo")
    parser.add_argument("--n-inner", type=int, default=None, help="inner iterations to time (default: all)")
    parser.add_argument("--profile", action="store_true", help="also print torch profiler's top operators")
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
    profiler = torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU]) if args.profile else None
    start = time.perf_counter()
    with profiler or contextlib.nullcontext():
        algo.learn(1)
    stage = time.perf_counter() - start
    rows = algo.pop_diagnostics()
    model = sum(r["seconds_model"] for r in rows)
    imagine = sum(r["seconds_imagine"] for r in rows)
    trpo = sum(r["seconds_trpo"] for r in rows)
    value_fit = sum(r["seconds_value_fit"] for r in rows)
    scale = full_inner / n_inner
    print(
        f"{args.algo} on {args.task}, 1 thread, {n_inner} of {full_inner} inner iterations timed"
        + (f" (x{scale:g} extrapolated)" if scale != 1 else "")
    )
    print(f"  collection (10k real steps) {collect:7.1f} s")
    print(f"  model training             {model * scale:7.1f} s  ({settings.n_model * full_inner} Adam steps)")
    print(
        f"  imagined rollouts          {imagine * scale:7.1f} s  "
        f"({settings.n_policy * full_inner * settings.samples_per_update / 1e6:.1f}M imagined steps)"
    )
    print(f"  TRPO policy steps          {trpo * scale:7.1f} s  ({settings.n_policy * full_inner} updates: GAE, CG, line search)")
    print(
        f"  value fits                 {value_fit * scale:7.1f} s  "
        f"({settings.n_policy * full_inner} fits of {settings.value_epochs} epochs of {settings.value_batch_size})"
    )
    other = stage - model - imagine - trpo - value_fit
    print(f"  other                      {other * scale:7.1f} s")
    print(f"  seconds per stage          {collect + stage * scale:7.1f} s")
    if profiler is not None:
        print(profiler.key_averages().table(sort_by="self_cpu_time_total", row_limit=15))


if __name__ == "__main__":
    main()
