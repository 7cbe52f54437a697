"""Imagined rollouts: looking for ended rollouts after every step against looking once per block.

    python benchmarks/bench_imagine.py [--tasks walker2d,ant,hopper,humanoid,halfcheetah] [--repeats 10] [--fixed 4,8,16]

For each task, SLBO (the paper's settings, one thread) collects one stage of real data and fits
its model for two inner iterations, so the model, the policy and the termination rate are those of
a first stage. Then TRPO-sized batches (8 rollouts x 500 steps) are imagined with
`check_every=1` (a look after every step, the per-step way), with the default adaptive blocks
and with fixed blocks (`--fixed`), interleaved, from the same reset states; the batches are
checked to be equal and the median milliseconds per batch printed.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time

import numpy as np
import torch

import algos
from algos.imagination import imagine, resampled
from harness.tasks import get_task


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--tasks", default="walker2d,ant,hopper,humanoid,halfcheetah")
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--fixed", default="4,8,16", help="fixed block lengths to time as well ('' for none)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    torch.set_flush_denormal(True)  # as SLBO's stages run
    fixed = [int(k) for k in args.fixed.split(",") if k]
    lengths: list[int | None] = [1, None, *fixed]  # 1: a look after every step; None: adaptive blocks
    print(
        f"{'task':<12} {'ends/step':>9} {'per step':>9} {'blocks':>7} {'ratio':>6}"
        + "".join(f"{f'fixed {k}':>9}" for k in fixed)
        + "   (ms per batch, median)"
    )
    for name in args.tasks.split(","):
        task = get_task(name)
        cls, settings = algos.get("slbo")
        algo = cls(task, dataclasses.replace(settings, n_inner=2, n_policy=5), seed=0)
        algo.learn(settings.samples_per_stage)  # one stage: real data, 2 x (model fit, 5 TRPO updates)
        s = algo.settings
        starts = algo.resets(2000)  # fresh reset states, the same draws for every block length
        times: dict[int | None, list[float]] = {k: [] for k in lengths}
        for r in range(args.repeats):
            out = {}
            for k in lengths:
                start = time.perf_counter()
                out[k] = imagine(
                    algo.policy,
                    algo.model,
                    resampled(starts, np.random.default_rng(r)),
                    task.reward_fn,
                    task.termination_fn,
                    s.imagined_rollouts,
                    s.imagined_horizon,
                    np.random.default_rng(r),
                    k,
                )
                times[k].append(time.perf_counter() - start)
            for k in lengths[1:]:
                if not all(torch.equal(a, b) for a, b in zip(out[1], out[k])):
                    raise SystemExit(f"{name}: the batch of blocks of {k or 'adaptive'} differs from the per-step one")
        ends = float(out[1].terminals.float().mean())
        ms = {k: statistics.median(v) * 1e3 for k, v in times.items()}
        print(
            f"{name:<12} {ends:>9.4f} {ms[1]:>9.1f} {ms[None]:>7.1f} {ms[1] / ms[None]:>6.2f}"
            + "".join(f"{ms[k]:>9.1f}" for k in fixed)
        )


if __name__ == "__main__":
    main()
