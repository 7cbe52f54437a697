"""Env steps per second for every task with uniform random actions (one process, one thread).

python benchmarks/bench_envs.py [--steps 5000]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from harness.tasks import get_task, names


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--steps", type=int, default=5000)
    args = parser.parse_args()
    print(f"{'task':<14} {'obs':>4} {'act':>4} {'dt':>6} {'steps/s':>9}")
    for name in names():
        task = get_task(name)
        env = task.make_env()
        rng = np.random.default_rng(0)
        env.reset(seed=0)
        actions = rng.uniform(-1, 1, size=(args.steps, task.act_dim))
        start = time.perf_counter()
        for action in actions:
            _, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                env.reset()
        rate = args.steps / (time.perf_counter() - start)
        dt = f"{task.control_dt:.3f}" if task.control_dt else "-"
        print(f"{name:<14} {task.obs_dim:>4} {task.act_dim:>4} {dt:>6} {rate:>9.0f}")


if __name__ == "__main__":
    main()
