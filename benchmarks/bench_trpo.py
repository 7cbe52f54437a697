"""TRPO speed: one update on 4000 halfcheetah samples, and end-to-end env steps/s (collection +
updates, one thread) of our TRPO against sb3-contrib's TRPO with the same settings.

    .venv/bin/python benchmarks/bench_trpo.py [--samples 40000] [--task halfcheetah]
    .venv/bin/python benchmarks/bench_trpo.py --curves swimmer halfcheetah [--seeds 3]

`--curves` instead measures learning: the return of the stochastic policy (5 episodes) at
0, 50k, 100k and 200k real samples for each task and seed.

sb3-contrib settings matching the paper's TRPO table: policy 32-32 tanh and value 64-64 tanh
(separate networks), n_steps=4000 with the policy step on the full batch, cg_max_steps=10,
cg_damping=0.1, target_kl=0.01, 10 halvings (shrinking factor 0.5), value fit Adam lr 1e-3 with
n_critic_updates=5 epochs of minibatches of 64, GAE 0.99/0.95, standardised advantages. sb3 gets
no observation normalisation (VecNormalize would only add per-step cost to its side).
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

torch.set_num_threads(1)

from algos.common.trpo_step import TransitionBatch, trpo_update  # noqa: E402
from algos.trpo import TRPO, ModelFreeTRPOSettings  # noqa: E402
from harness.record.evaluation import evaluate  # noqa: E402
from harness.tasks import get_task  # noqa: E402


def time_one_update(task_name: str, repeats: int = 10) -> list[float]:
    """Seconds per trpo_update on one real 4000-sample batch (collected by the initial policy)."""
    algo = TRPO(get_task(task_name), ModelFreeTRPOSettings(samples_per_update=4001, n_envs=1), seed=0)
    algo.learn(4000)  # fills the partial batch without updating
    batch = TransitionBatch(**{k: torch.from_numpy(v[:4000].copy()) for k, v in algo._buf.items()})
    algo.normaliser.update(batch.obs)
    times = []
    for _ in range(repeats + 1):
        start = time.perf_counter()
        trpo_update(algo.policy, algo.value_fn, algo.value_fitter, batch, algo.settings, 0.0, algo.fit_generator)
        times.append(time.perf_counter() - start)
    return times[1:]  # the first call pays one-off costs


def ours_steps_per_second(task_name: str, samples: int) -> tuple[float, float]:
    algo = TRPO(get_task(task_name), ModelFreeTRPOSettings(), seed=0)
    start = time.perf_counter()
    algo.learn(samples)
    elapsed = time.perf_counter() - start
    update_s = sum(r["update_seconds"] for r in algo.pop_diagnostics())
    return samples / elapsed, update_s / elapsed


def sb3_steps_per_second(task_name: str, samples: int) -> float:
    from sb3_contrib import TRPO as SB3TRPO

    model = SB3TRPO(
        "MlpPolicy",
        get_task(task_name).make_env(),
        learning_rate=1e-3,
        n_steps=4000,
        batch_size=64,
        gamma=0.99,
        gae_lambda=0.95,
        cg_max_steps=10,
        cg_damping=0.1,
        line_search_shrinking_factor=0.5,
        line_search_max_iter=10,
        n_critic_updates=5,
        normalize_advantage=True,
        target_kl=0.01,
        sub_sampling_factor=1,
        seed=0,
        device="cpu",
        verbose=0,
        policy_kwargs=dict(net_arch=dict(pi=[32, 32], vf=[64, 64]), activation_fn=torch.nn.Tanh, log_std_init=0.0),
    )
    start = time.perf_counter()
    model.learn(samples)
    return samples / (time.perf_counter() - start)


def curves(task_names: list[str], seeds: int, points: list[int]) -> None:
    for task_name in task_names:
        for seed in range(seeds):
            algo = TRPO(get_task(task_name), ModelFreeTRPOSettings(total_samples=points[-1]), seed=seed)
            row = []
            for target in points:
                algo.learn(target - algo.samples)
                row.append(f"{target // 1000}k: {evaluate(algo, algo.task, seed, 5, deterministic=False).mean():8.1f}")
            print(f"{task_name:12s} seed {seed}  " + "  ".join(row), flush=True)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--task", default="halfcheetah")
    parser.add_argument("--samples", type=int, default=40_000)
    parser.add_argument("--curves", nargs="*", help="tasks to measure learning on instead of speed")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--points", type=int, nargs="*", default=[0, 50_000, 100_000, 200_000])
    args = parser.parse_args()
    if args.curves:
        curves(args.curves, args.seeds, args.points)
        return
    task = get_task(args.task)
    print(f"task {task.name} (obs {task.obs_dim}, act {task.act_dim}), torch threads {torch.get_num_threads()}")
    times = time_one_update(args.task)
    print(
        f"trpo_update on 4000 samples: median {statistics.median(times) * 1e3:.1f} ms, "
        f"min {min(times) * 1e3:.1f} ms over {len(times)}"
    )
    ours, update_share = ours_steps_per_second(args.task, args.samples)
    print(f"ours       : {ours:8.0f} env steps/s over {args.samples} samples ({update_share * 100:.0f}% of the time in updates)")
    theirs = sb3_steps_per_second(args.task, args.samples)
    print(f"sb3-contrib: {theirs:8.0f} env steps/s over {args.samples} samples")
    print(f"ratio ours / sb3-contrib: {ours / theirs:.2f}x")


if __name__ == "__main__":
    main()
