"""The compiled kernels against the PyTorch fast path, in one process, interleaved.

    python benchmarks/bench_kernels.py [--task halfcheetah] [--repeats 7]

After one SLBO stage on the task (paper settings but 1 inner iteration of 100 model and 6 policy
steps), times the value fit (4,000 samples, 5 epochs of 64) and an imagined batch (8 x 500 steps)
with the compiled kernels and with the PyTorch fast path (median of --repeats, alternating), then
a SAC step on the task with its Qs' narrow output layer multiplied transposed and straight. Also
prints how closely that first stage's diagnostics agree when it is learned on either path from the
same seed (they agree to float rounding, then drift apart as reruns on another CPU do).
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time

import numpy as np
import torch

import algos
import algos.sac
from algos.common import compiled
from algos.imagination import imagine
from harness.tasks import get_task

torch.set_num_threads(1)


def _path(use_compiled: bool) -> None:
    """Switch between the compiled kernels and the PyTorch fast path for what is built next."""
    compiled._state.clear()
    if not use_compiled:
        compiled._state.update({"available": False, "reason": "benchmark", "noted": True})


def _stage(task, settings, use_compiled: bool):
    _path(use_compiled)
    torch.manual_seed(0)
    cls, _ = algos.get("slbo")
    algo = cls(task, settings, seed=0)
    algo.learn(settings.samples_per_stage)
    return algo


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--task", default="halfcheetah")
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()
    task = get_task(args.task)
    _, settings = algos.get("slbo")
    settings = dataclasses.replace(settings, n_inner=1, n_model=100, n_policy=6)
    stages = {path: _stage(task, settings, path) for path in (True, False)}
    rows = {path: algo.pop_diagnostics()[0] for path, algo in stages.items()}
    print(f"{args.task}: first stage's diagnostics, compiled / PyTorch fast path")
    for key in ("model_loss", "value_loss", "kl", "surrogate_improvement", "imagined_return"):
        if key in rows[True]:
            print(f"  {key:<22} {rows[True][key]:.6g} / {rows[False][key]:.6g}")

    algo = stages[True]
    batch = algo._imagine(
        algo.policy,
        algo.model,
        algo.resets,
        task.reward_fn,
        task.termination_fn,
        settings.imagined_rollouts,
        settings.imagined_horizon,
        algo.imagine_rng,
    )
    obs_n = algo.normaliser(batch.obs)
    targets = torch.randn(len(obs_n), generator=torch.Generator().manual_seed(0))
    starts = algo.resets(2000)
    fitters = {}
    for path in (True, False):
        _path(path)
        fitters[path] = algos.common.value.make_value_fitter(algo.value_fn, settings.value_lr)
    if type(fitters[True]) is type(fitters[False]):
        raise SystemExit(f"both paths built a {type(fitters[True]).__name__}: numba does not run here")
    times: dict[str, dict[bool, list[float]]] = {"value fit": {True: [], False: []}, "imagined batch": {True: [], False: []}}
    for r in range(args.repeats):
        for path in (True, False):
            _path(path)
            start = time.perf_counter()
            fitters[path].fit(obs_n, targets, settings.value_epochs, settings.value_batch_size, torch.Generator().manual_seed(r))
            times["value fit"][path].append(time.perf_counter() - start)
            start = time.perf_counter()
            imagine(
                algo.policy,
                algo.model,
                algos.imagination.resampled(starts, np.random.default_rng(r)),
                task.reward_fn,
                task.termination_fn,
                settings.imagined_rollouts,
                settings.imagined_horizon,
                np.random.default_rng(r),
            )
            times["imagined batch"][path].append(time.perf_counter() - start)
    _path(True)
    cls, sac_settings = algos.get("sac")
    sac = cls(task, dataclasses.replace(sac_settings, learning_starts=1000), seed=0)
    sac.learn(1300)
    narrow = algos.sac.NARROW
    times["SAC step"] = {True: [], False: []}
    for _ in range(args.repeats):
        for path in (True, False):
            algos.sac.NARROW = narrow if path else 0
            start = time.perf_counter()
            sac.learn(50)
            times["SAC step"][path].append((time.perf_counter() - start) / 50)
    algos.sac.NARROW = narrow
    print(f"median ms of {args.repeats}: compiled (SAC: narrow layer transposed) / PyTorch fast path (straight), ratio")
    for name, by_path in times.items():
        fast, plain = (statistics.median(by_path[p]) * 1e3 for p in (True, False))
        print(f"  {name:<15} {fast:8.2f} / {plain:8.2f}   {plain / fast:.2f}x")


if __name__ == "__main__":
    main()
