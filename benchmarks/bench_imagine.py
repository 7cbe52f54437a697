"""Imagined rollouts: looking for ended rollouts after every step against looking once per block.

    python benchmarks/bench_imagine.py [--tasks walker2d,ant,hopper,humanoid,halfcheetah] [--repeats 10]

For each task, SLBO (the paper's settings, one thread) collects one stage of real data and fits
its model for two inner iterations, so the model, the policy and the termination rate are those of
a first stage. Then TRPO-sized batches (8 rollouts x 500 steps) are imagined with
`check_every=1` (a look after every step, the per-step way) and with the default adaptive blocks,
interleaved, from the same reset states; the batches are checked to be equal and the median milliseconds per batch printed.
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
    args = parser.parse_args()
    torch.set_num_threads(1)
    torch.set_flush_denormal(True)  # as SLBO's stages run
    print(f"{'task':<12} {'ends/step':>9} {'per step ms':>12} {'blocks ms':>10} {'ratio':>6}")
    for name in args.tasks.split(","):
        task = get_task(name)
        cls, settings = algos.get("slbo")
        algo = cls(task, dataclasses.replace(settings, n_inner=2, n_policy=5), seed=0)
        algo.learn(settings.samples_per_stage)  # one stage: real data, 2 x (model fit, 5 TRPO updates)
        s = algo.settings
        starts = algo.resets(2000)  # fresh reset states, drawn the same way for both
        times: dict[int | None, list[float]] = {1: [], None: []}
        for r in range(args.repeats):
            out = {}
            for check_every in times:
                start = time.perf_counter()
                out[check_every] = imagine(algo.policy, algo.model, resampled(starts, np.random.default_rng(r)), task.reward_fn, task.termination_fn,
                                           s.imagined_rollouts, s.imagined_horizon, np.random.default_rng(r),
                                           check_every)
                times[check_every].append(time.perf_counter() - start)
            if not all(torch.equal(a, b) for a, b in zip(out[1], out[None])):
                raise SystemExit(f"{name}: the blocked batch differs from the per-step one")
        ends = float(out[1].terminals.float().mean()) if task.termination_fn is not None else 0.0
        per_step, blocks = (statistics.median(times[k]) * 1e3 for k in (1, None))
        print(f"{name:<12} {ends:>9.4f} {per_step:>12.1f} {blocks:>10.1f} {per_step / blocks:>6.2f}")


if __name__ == "__main__":
    main()
