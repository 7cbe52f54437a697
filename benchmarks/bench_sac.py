"""SAC throughput: env steps/s including one gradient step per env step, ours vs stable-baselines3.

All on the same env and one thread, with the same network sizes (policy 32-32, twin Q 256-256;
sac-v1 also a 256-256 V), batch 256, a 1M buffer, train_freq 1, gradient_steps 1. Each first runs
`--warmup` steps (uniform random actions for ours, SB3's learning_starts) plus 200 untimed steps
with updates, then `--steps` timed steps, every one with its gradient step. The timed steps
alternate between the implementations in `--chunks` chunks so that a change in the machine's load
(it is shared) hits all alike; the throughput is total steps / total time. Also prints the memory
of a 1M replay buffer on humanoid.

Implementations (`--impls`): `sac` (ours, critic-then-actor), `sac-simultaneous` (ours with
update_order=simultaneous, the one-backward update), `sac-v1` (the paper's SAC), `sb3`.

    .venv/bin/python benchmarks/bench_sac.py [--task halfcheetah] [--steps 3000] [--chunks 3] \
        [--impls sac,sac-simultaneous,sac-v1,sb3]
"""

from __future__ import annotations

import argparse
import time
from typing import Callable

import torch

torch.set_num_threads(1)

import dataclasses  # noqa: E402

import algos  # noqa: E402
from algos.replay import buffer_nbytes  # noqa: E402
from harness.tasks import get_task  # noqa: E402


def ours(task, warmup: int, seed: int, name: str = "sac", **overrides) -> Callable[[int], None]:
    cls, settings = algos.get(name)
    agent = cls(task, dataclasses.replace(settings, learning_starts=warmup, **overrides), seed=seed)
    agent.learn(warmup + 200)  # the first updates (allocator, MKL kernel choice) are not timed
    return agent.learn


BUILDERS = {
    "sac": lambda task, warmup, seed: ours(task, warmup, seed),
    "sac-simultaneous": lambda task, warmup, seed: ours(task, warmup, seed, update_order="simultaneous"),
    "sac-v1": lambda task, warmup, seed: ours(task, warmup, seed, "sac-v1"),
}


def sb3(task, warmup: int, seed: int) -> Callable[[int], None]:
    from stable_baselines3 import SAC as SB3SAC

    model = SB3SAC(
        "MlpPolicy",
        task.make_env(),
        learning_rate=3e-4,
        buffer_size=1_000_000,
        learning_starts=warmup,
        batch_size=256,
        tau=0.005,
        gamma=0.99,
        train_freq=1,
        gradient_steps=1,
        ent_coef="auto",
        policy_kwargs=dict(net_arch=dict(pi=[32, 32], qf=[256, 256])),
        seed=seed,
        device="cpu",
        verbose=0,
    )
    model.learn(warmup + 200)
    return lambda n: model.learn(n, reset_num_timesteps=False)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="halfcheetah")
    parser.add_argument("--steps", type=int, default=3000, help="timed steps per implementation")
    parser.add_argument("--chunks", type=int, default=3, help="alternating timed chunks")
    parser.add_argument("--warmup", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--impls", default="sac,sb3", help="comma-separated: sac, sac-simultaneous, sac-v1, sb3")
    args = parser.parse_args()
    task = get_task(args.task)
    print(
        f"task {task.name} ({task.env_id}, obs {task.obs_dim}, act {task.act_dim}), torch threads "
        f"{torch.get_num_threads()}, {args.steps} timed steps each after {args.warmup} + 200 untimed"
    )
    builders = {**BUILDERS, "sb3": sb3}
    runners = {name: builders[name](task, args.warmup, args.seed) for name in args.impls.split(",")}
    elapsed = dict.fromkeys(runners, 0.0)
    chunk = args.steps // args.chunks
    for _ in range(args.chunks):
        for name, learn in runners.items():
            t0 = time.perf_counter()
            learn(chunk)
            elapsed[name] += time.perf_counter() - t0
    rate = {name: chunk * args.chunks / t for name, t in elapsed.items()}
    for name, r in rate.items():
        print(f"{name + ':':18s}{r:8.1f} env steps/s (incl. 1 gradient step each)")
    if "sb3" in rate:
        for name in rate:
            if name != "sb3":
                print(f"ratio {name} / sb3: {rate[name] / rate['sb3']:.2f}x")
    hum = get_task("humanoid")
    nbytes = buffer_nbytes(1_000_000, hum.obs_dim, hum.act_dim)
    print(f"1M replay buffer on humanoid (obs {hum.obs_dim}, act {hum.act_dim}): {nbytes:,} bytes ({nbytes / 2**20:.0f} MiB)")


if __name__ == "__main__":
    main()
